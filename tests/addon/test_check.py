"""`goral check` end to end, as CI runs it: a small room baked into a baseline, then checked
against it after a new seed (noise passes), a 5 % change of one material (that object
alone fails), and bad inputs (exit 2, nothing written). Also `blender -b --command goral
check`, whose handler is the same command line."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from goral.addon import commands

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scenes"))
import blends  # noqa: E402

OBJECTS = ("Floor", "Ceiling", "Walls", "Lamp", "Crate")
WIDTH, HEIGHT = 32, 24


def quad(corners, facing) -> list:
    """A quad's corners in the order whose normal points along ``facing``."""
    a, b, c = (np.asarray(p, float) for p in corners[:3])
    return list(corners) if np.dot(np.cross(b - a, c - a), facing) > 0 else list(reversed(corners))


def box_faces(low, high, inward: bool) -> dict:
    """The faces of an axis-aligned box by the axis each faces out along; they face in
    (a room's) or out (a crate's)."""
    (x0, y0, z0), (x1, y1, z1) = low, high
    faces = {(0, 0, -1): [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0)],
             (0, 0, 1): [(x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)],
             (0, -1, 0): [(x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1)],
             (0, 1, 0): [(x0, y1, z0), (x1, y1, z0), (x1, y1, z1), (x0, y1, z1)],
             (-1, 0, 0): [(x0, y0, z0), (x0, y1, z0), (x0, y1, z1), (x0, y0, z1)],
             (1, 0, 0): [(x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (x1, y0, z1)]}
    sign = -1 if inward else 1
    return {side: quad(corners, [sign * s for s in side]) for side, corners in faces.items()}


def quads(scene, name: str, faces: list, material):
    vertices = [v for face in faces for v in face]
    return blends.mesh_object(scene, name, vertices, [range(4 * i, 4 * i + 4) for i in range(len(faces))], material)


def room(path: Path, crate=(0.6, 0.5, 0.3)) -> Path:
    """A closed 2 m room lit by a ceiling panel, a crate on its floor, a camera inside; no
    world (the empty factory scene has none), so nothing but the panel lights it."""
    scene = blends.empty_scene()
    scene.render.resolution_x, scene.render.resolution_y = WIDTH, HEIGHT
    walls = box_faces((-1, -1, 0), (1, 1, 2), inward=True)
    quads(scene, "Floor", [walls[(0, 0, -1)]], blends.material("Floor", base=(0.5, 0.45, 0.4)))
    quads(scene, "Ceiling", [walls[(0, 0, 1)]], blends.material("Ceiling", base=(0.8, 0.8, 0.8)))
    quads(scene, "Walls", [walls[side] for side in ((0, -1, 0), (0, 1, 0), (-1, 0, 0), (1, 0, 0))],
          blends.material("Walls", base=(0.7, 0.7, 0.65)))
    lamp = quad([(-0.3, -0.3, 1.98), (0.3, -0.3, 1.98), (0.3, 0.3, 1.98), (-0.3, 0.3, 1.98)], (0, 0, -1))
    quads(scene, "Lamp", [lamp], blends.material("Lamp", base=(0.0, 0.0, 0.0), emission=(1.0, 0.95, 0.9),
                                                 strength=8.0))
    sides = box_faces((-0.25, -0.05, 0.0), (0.25, 0.45, 0.5), inward=False)
    quads(scene, "Crate", [face for side, face in sides.items() if side != (0, 0, -1)],
          blends.material("Crate", base=crate))
    blends.aim(blends.camera(scene, location=(0.0, -0.95, 1.2)), (0.0, 0.3, 0.35))
    return blends.save(path)


def check(*args, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """``python -m goral check …`` in a child process, jobs in it (no farm to start)."""
    return subprocess.run([sys.executable, "-m", "goral", "check", *map(str, args), "--workers", "0"],
                          capture_output=True, text=True, cwd=cwd, timeout=300)


@pytest.fixture(scope="module")
def baselined(tmp_path_factory) -> Path:
    """A folder with room.blend, its baseline (medium quality, seed 0) and a form-factor cache."""
    folder = tmp_path_factory.mktemp("check")
    room(folder / "room.blend")
    done = check(folder / "room.blend", "--baseline", folder / "baseline.json", "--update", "--quality", "medium",
                 "--cache", folder / "cache")
    assert done.returncode == 0, done.stderr
    return folder


def test_update_writes_a_baseline_with_its_settings_and_render(baselined):
    report = blends.report(baselined / "baseline.json")
    assert set(report["objects"]) == set(OBJECTS)
    assert report["settings"]["quality"] == "medium" and report["settings"]["seed"] == 0
    assert report["settings"]["resolution"] == [WIDTH, HEIGHT]
    assert report["renders"] == ["baseline.exr"]                    # relative to the baseline
    assert oiio.ImageBuf(str(baselined / "baseline.exr")).spec().width == WIDTH


def test_a_new_seed_is_noise_and_passes_through_blender_s_command_handler(baselined, capsys):
    """In this process, through the handler `blender -b --command goral` calls."""
    code = commands.execute(["check", str(baselined / "room.blend"), "--baseline", str(baselined / "baseline.json"),
                             "--seed", "3", "--workers", "0", "--cache", str(baselined / "cache"),
                             "--junit", str(baselined / "noise.xml")])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "within tolerance" in out and "DRIFTED" not in out
    lines = out.splitlines()
    nearest = lines[lines.index(next(line for line in lines if line.startswith("object  band"))) + 1].split()
    assert nearest[-1] == "ok" and float(nearest[4]) != 0.0, out      # the row nearest its limit: seed 3 moved it
    suite = ET.parse(baselined / "noise.xml").getroot()
    assert suite.get("tests") == str(len(OBJECTS) + 1) and suite.get("failures") == "0"


@pytest.fixture(scope="module")
def drifted(baselined) -> tuple[subprocess.CompletedProcess, Path]:
    """The room with the crate's base colour 5 % brighter, checked with --junit and --diff.

    At 3 %: medium's default (6 %) is above what seeds do to the noisiest sample scene
    (docs/ci.md); this room's objects vary by 0.8 % between seeds, and the crate's 5 %
    moves the others by 0.4 % at most."""
    changed = room(baselined / "changed.blend", crate=(0.63, 0.525, 0.315))
    done = check(changed, "--baseline", baselined / "baseline.json", "--cache", baselined / "cache",
                 "--tolerance", "3%", "--junit", baselined / "drift.xml", "--diff", baselined / "drift.png")
    return done, baselined


def test_a_five_percent_brighter_material_fails_its_object_alone(drifted):
    done, _ = drifted
    assert done.returncode == 4, done.stdout + done.stderr
    rows = [line.split() for line in done.stdout.splitlines() if line.endswith("DRIFTED")]
    assert {(row[0], row[1]) for row in rows} == {("Crate", "R"), ("Crate", "G"), ("Crate", "B")}, done.stdout
    for row in rows:                                   # ≥ 5 %: the light it sends back adds a little
        assert 5.0 <= float(row[4]) < 8.0 and row[6] == "3", row
    assert "drifted: 1 of 6 tests (Crate)" in done.stdout


def test_the_junit_report_holds_one_failing_testcase_naming_the_object(drifted):
    _, folder = drifted
    root = ET.parse(folder / "drift.xml").getroot()
    assert root.tag == "testsuites" and root.get("tests") == "6" and root.get("failures") == "1"
    (suite,) = root.findall("testsuite")
    assert suite.get("name") == "changed" and suite.get("tests") == "6" and suite.get("failures") == "1"
    cases = suite.findall("testcase")
    assert sorted(case.get("name") for case in cases) == sorted([*OBJECTS, "render"])
    assert {case.get("classname") for case in cases} == {"goral.check.changed"}
    failing = [case for case in cases if case.find("failure") is not None]
    assert [case.get("name") for case in failing] == ["Crate"]
    message = failing[0].find("failure").get("message")
    assert message.startswith("Crate drifted: R +") and "G +" in message and "B +" in message


def test_the_diff_image_is_baseline_new_and_heat_map_side_by_side(drifted):
    _, folder = drifted
    spec = oiio.ImageBuf(str(folder / "drift.png")).spec()
    assert (spec.width, spec.height, spec.nchannels) == (3 * WIDTH, HEIGHT, 3)


def test_the_help_states_each_quality_s_default_tolerances(capsys):
    assert commands.execute(["check", "--help"]) == 0
    help_text = " ".join(capsys.readouterr().out.split())
    assert "medium: 6 %, pixels 8 %, blocks 4 %" in help_text and "--update" in help_text


def test_a_missing_baseline_exits_2_with_one_line_and_writes_nothing(baselined, tmp_path, capsys):
    missing = tmp_path / "nowhere.json"
    args = ["check", str(baselined / "room.blend"), "--baseline", str(missing), "--junit", str(tmp_path / "j.xml"),
            "--diff", str(tmp_path / "d.png")]
    assert commands.execute(args) == 2
    err = capsys.readouterr().err
    assert err.count("goral: error:") == 1 and f"baseline {missing} does not exist" in err and "--update" in err
    assert list(tmp_path.iterdir()) == []


def test_a_baseline_of_another_scene_exits_2_and_writes_nothing(baselined, tmp_path):
    report = blends.report(baselined / "baseline.json")
    report["objects"]["Ghost"] = {"area_m2": 1.0, "mean_radiance": [0.1, 0.1, 0.1]}
    other = tmp_path / "other.json"
    other.write_text(json.dumps(report))
    shutil.copy(baselined / "baseline.exr", tmp_path / "baseline.exr")
    before = sorted(tmp_path.iterdir())
    done = check(baselined / "room.blend", "--baseline", other, "--cache", baselined / "cache",
                 "--junit", tmp_path / "j.xml", "--diff", tmp_path / "d.png")
    assert done.returncode == 2, done.stdout + done.stderr
    errors = [line for line in done.stderr.splitlines() if line.startswith("goral: error:")]
    assert len(errors) == 1 and "the scene has no Ghost" in errors[0] and "--update" in errors[0]
    assert "Traceback" not in done.stderr and "status" not in done.stdout           # no table either
    assert sorted(tmp_path.iterdir()) == before


def ci_job_script(job: str) -> str:
    """The shell of a job in docs/ci.md: GitLab's ``script``, or GitHub's check step's ``run``."""
    import yaml

    text = (Path(__file__).resolve().parents[2] / "docs" / "ci.md").read_text()
    blocks = [yaml.safe_load(block.split("\n", 1)[1]) for block in text.split("```yaml")[1:]
              for block in [block.split("```")[0]]]
    if job == "gitlab":
        return "\n".join(next(b for b in blocks if "goral-check" in b)["goral-check"]["script"])
    steps = next(b for b in blocks if "jobs" in b)["jobs"]["goral-check"]["steps"]
    return next(step["run"] for step in steps if step.get("name") == "goral check, every scene")


@pytest.mark.parametrize("job", ["gitlab", "github"])
def test_the_documented_ci_job_checks_a_scene_repository_and_keeps_its_reports(job, baselined, tmp_path):
    """docs/ci.md's check loop, run by bash in a scene repository as the job runs it, with
    this environment as its .venv (installing one is the job's part that runs only there):
    one scene as baselined passes, one with its crate 15 % brighter (past medium's default
    6 %) fails, the loop exits 1,
    and every scene's JUnit report and diff image is there for the artefacts."""
    repository = tmp_path / "scenes_repository"
    (repository / "scenes").mkdir(parents=True)
    (repository / "baselines").mkdir()
    for name in ("kept", "changed"):
        shutil.copy(baselined / "baseline.json", repository / "baselines" / f"{name}.json")
    shutil.copy(baselined / "baseline.exr", repository / "baselines")        # the render both name
    shutil.copy(baselined / "room.blend", repository / "scenes" / "kept.blend")
    room(repository / "scenes" / "changed.blend", crate=tuple(1.15 * c for c in (0.6, 0.5, 0.3)))
    shutil.copytree(baselined / "cache", repository / ".goral-cache")
    (repository / ".venv").symlink_to(Path(sys.prefix))
    done = subprocess.run(["bash", "-e", "-c", ci_job_script(job)], cwd=repository, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 1, done.stdout[-2000:] + done.stderr[-2000:]
    assert sorted(p.name for p in (repository / "reports").iterdir()) == [
        "changed.png", "changed.xml", "kept.png", "kept.xml"]
    failures = {name: int(ET.parse(repository / "reports" / f"{name}.xml").getroot().get("failures"))
                for name in ("kept", "changed")}
    assert failures["kept"] == 0 and failures["changed"] >= 1, failures
