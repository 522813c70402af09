"""Where `python -m goral bake` writes: never over its input or one output over another,
refused up front with one line for folders and paths too long, and no temporaries left."""

from __future__ import annotations

import ast
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(Path(__file__).resolve().parent))  # importlib mode: find the helpers
import blends  # noqa: E402

from goral import cli  # noqa: E402
from goral.addon import outputs  # noqa: E402
from goral.addon.outputs import Folding, Output, UsageError  # noqa: E402

FAST = ["--workers", "0", "--no-cache", "--patch-size", "0.5", "--quiet"]


@pytest.fixture()
def furnace(tmp_path) -> Path:
    copy = tmp_path / "furnace_box.blend"
    shutil.copy(blends.SAMPLES / "furnace_box.blend", copy)
    return copy


def tree(folder: Path) -> dict:
    """Every entry under ``folder``, symlinks not followed: a file by its digest, a link by
    its target."""
    found = {}
    for root, folders, files in os.walk(folder):
        for name in folders + files:
            path = Path(root, name)
            if path.is_symlink():
                found[str(path.relative_to(folder))] = ("link", os.readlink(path))
            elif path.is_dir():
                found[str(path.relative_to(folder))] = ("folder",)
            else:
                found[str(path.relative_to(folder))] = ("file", blends.digest(path))
    return found


def goral(capsys, *args) -> tuple[int, str]:
    """``goral bake …`` in this process (no interpreter to start): its exit code and last line."""
    code = cli.main(["bake", *map(str, args)])
    lines = capsys.readouterr().err.strip().splitlines()
    return code, lines[-1] if lines else ""


# --- the collisions of issue 22, as a user meets them ---------------------------------------
@pytest.mark.parametrize("flags, message", [
    (["--report", "furnace_box.blend"], "goral: error: --report furnace_box.blend is the input scene: "),
    (["-o", "o.blend", "--report", "o.blend"], "goral: error: -o o.blend and --report o.blend are the same file: "
                                               "give each output its own path"),
    (["-o", "x.png", "--render", "x.png"], "goral: error: -o x.png and --render x.png are the same file: "),
])
def test_issue_22_collisions_exit_2_and_change_nothing(tmp_path, furnace, flags, message):
    before = tree(tmp_path)
    done = blends.bake(furnace.name, *flags, *FAST, cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    assert blends.last_line(done).startswith(message), done.stderr
    assert "Traceback" not in done.stderr
    assert tree(tmp_path) == before


@pytest.fixture()
def layout(tmp_path, furnace):
    """The input, links to it and to its folder, a folder, and earlier outputs."""
    (tmp_path / "link.blend").symlink_to("furnace_box.blend")
    (tmp_path / "alias").symlink_to(".")
    (tmp_path / "renders" / "inner").mkdir(parents=True)
    (tmp_path / "inner-link").symlink_to("renders/inner")
    (tmp_path / "old.png").write_text("an earlier render")
    (tmp_path / "old-link.png").symlink_to("old.png")
    (tmp_path / "picture.png").symlink_to("furnace_box.blend")
    os.link(furnace, tmp_path / "hard.blend")
    return tmp_path


@pytest.mark.parametrize("scene, flags, message", [
    ("furnace_box.blend", ["-o", "furnace_box.blend"], "-o furnace_box.blend is the input scene: a bake never writes "
                                                       "over its input; give the output another path"),
    ("furnace_box.blend", ["--render", "furnace_box.blend"], "--render furnace_box.blend: use a .exr"),
    ("furnace_box.blend", ["--render", "picture.png"], "--render picture.png is the input scene furnace_box.blend "
                                                       "(the same file by another name)"),
    ("furnace_box.blend", ["--report", "link.blend"], "--report link.blend is the input scene furnace_box.blend "
                                                      "(the same file by another name)"),
    ("link.blend", ["-o", "furnace_box.blend"], "-o furnace_box.blend is the input scene link.blend"),
    ("furnace_box.blend", ["-o", "alias/furnace_box.blend"], "-o alias/furnace_box.blend is the input scene"),
    ("furnace_box.blend", ["--report", "hard.blend"], "--report hard.blend is the input scene"),
    ("furnace_box.blend", ["--report", "furnace_box_baked.blend"],
     "the default output furnace_box_baked.blend and --report furnace_box_baked.blend are the same file"),
    ("furnace_box.blend", ["--render", "v.png", "--render", "v.png"], "--render v.png and --render v.png are the "
                                                                      "same file"),
    ("furnace_box.blend", ["--render", "alias/v.png", "--report", "v.png"], "--render alias/v.png and --report "
                                                                            "v.png are the same file"),
    ("furnace_box.blend", ["--render", "new/../v.png", "--report", "v.png"], "--render new/../v.png and --report "
                                                                             "v.png are the same file"),
    ("furnace_box.blend", ["--render", "inner-link/../v.png", "--report", "renders/v.png"],     # not ./v.png
     "--render inner-link/../v.png and --report renders/v.png are the same file"),
    ("furnace_box.blend", ["--render", "old-link.png", "--report", "old.png"], "--render old-link.png and --report "
                                                                               "old.png are the same file"),
    ("furnace_box.blend", ["--render", "alias/renders/a.png", "-o", "renders/a.png"],
     "-o renders/a.png and --render alias/renders/a.png are the same file"),
])
def test_outputs_that_are_the_input_or_each_other_exit_2_and_change_nothing(layout, capsys, monkeypatch, scene,
                                                                          flags, message):
    monkeypatch.chdir(layout)
    before = tree(layout)
    code, line = goral(capsys, scene, *flags)
    assert code == 2 and line.startswith(f"goral: error: {message}"), line
    assert tree(layout) == before


def test_differently_cased_names_are_different_files_where_the_file_system_says_so(tmp_path, furnace, capsys,
                                                                                  monkeypatch):
    if outputs.folding(tmp_path).case:
        pytest.skip("this file system folds case: the unit test below covers it")
    monkeypatch.chdir(tmp_path)
    before = blends.digest(furnace)
    code, line = goral(capsys, furnace.name, "-o", "FURNACE_BOX.blend", "--render", "v.png", "--render", "V.png",
                       *FAST)
    assert code == 0, line
    assert blends.digest(furnace) == before
    assert {p.name for p in tmp_path.iterdir()} == {"furnace_box.blend", "FURNACE_BOX.blend", "v.png", "V.png"}


def test_an_output_through_a_symlink_and_dot_dot_goes_where_the_os_puts_it(layout, capsys, monkeypatch):
    """inner-link/../v.png is renders/v.png (the link leads into renders/inner), not ./v.png
    as os.path.abspath (and so tempfile.mkstemp's answer) would have it."""
    monkeypatch.chdir(layout)
    before = tree(layout)
    code, line = goral(capsys, "furnace_box.blend", "-o", "inner-link/../o.blend", "--render", "inner-link/../v.png",
                       *FAST)
    assert code == 0, line
    after = tree(layout)
    assert {p for p in after if p not in before} == {"renders/o.blend", "renders/v.png"}
    assert {p: v for p, v in after.items() if p in before} == before


def test_a_folding_file_system_makes_differently_cased_names_one_file(tmp_path, furnace):
    """The decision, with the file system's answer given (no case-insensitive folder can
    be mounted here: no vfat, and this kernel has no CONFIG_UNICODE for casefold)."""
    folds_case = lambda folder: Folding(case=True)                   # noqa: E731
    folds_unicode = lambda folder: Folding(unicode=True)             # noqa: E731
    pair = [Output("--render", tmp_path / "new" / "View.png"), Output("--report", tmp_path / "NEW" / "view.PNG")]
    with pytest.raises(UsageError, match="--render .*View.png and --report .*view.PNG are the same file"):
        outputs.check_outputs(furnace, pair, folds=folds_case)
    outputs.check_outputs(furnace, pair, folds=lambda folder: Folding())
    accents = [Output("--render", tmp_path / "caf\u00e9.png"), Output("--render", tmp_path / "cafe\u0301.png")]
    with pytest.raises(UsageError, match="are the same file"):
        outputs.check_outputs(furnace, accents, folds=folds_unicode)
    outputs.check_outputs(furnace, accents, folds=folds_case)        # case folding alone keeps them apart
    outputs.check_outputs(furnace, accents, folds=lambda folder: Folding())


def test_the_folding_probe_agrees_with_the_file_system_and_leaves_nothing(tmp_path):
    (tmp_path / "lower").write_text("")
    case = os.path.exists(tmp_path / "LOWER")
    (tmp_path / "caf\u00e9").write_text("")
    unicode = os.path.exists(tmp_path / "cafe\u0301")
    assert outputs.folding(tmp_path) == Folding(case=case, unicode=unicode)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["lower", "caf\u00e9"])


# --- names and paths too long, folders -------------------------------------------------------
def test_a_240_character_scene_name_bakes(tmp_path, furnace):
    source = tmp_path / ("f" * 234 + ".blend")
    furnace.rename(source)
    before = blends.digest(source)
    done = blends.bake(source.name, *FAST, "--report", "r.json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert blends.digest(source) == before
    assert {p.name for p in tmp_path.iterdir()} == {source.name, "f" * 234 + "_baked.blend", "r.json"}


def test_a_default_output_name_over_name_max_is_refused_up_front(tmp_path, furnace, capsys, monkeypatch):
    source = tmp_path / ("f" * 245 + ".blend")                       # fits; + "_baked" does not
    furnace.rename(source)
    monkeypatch.chdir(tmp_path)
    before = tree(tmp_path)
    code, line = goral(capsys, source.name)
    assert code == 2
    assert line.startswith(f"goral: error: the default output {'f' * 245}_baked.blend: the name ") and \
        line.endswith("is 257 bytes, over this file system's 255-byte limit for a name: give a shorter one")
    assert tree(tmp_path) == before


def deep_folder(tmp_path: Path, length: int) -> Path:
    """A folder whose absolute path is ``length`` bytes."""
    folder, left = tmp_path, length - len(os.fsencode(tmp_path))
    while left > 201:
        folder, left = folder / ("d" * 200), left - 201
    folder = folder / ("d" * (left - 1))
    folder.mkdir(parents=True)
    assert len(os.fsencode(folder)) == length
    return folder


def test_a_scene_over_blenders_path_limit_is_named_with_its_length(tmp_path, furnace):
    source = deep_folder(tmp_path, 1010) / "furnace_box.blend"         # 1028 bytes
    shutil.copy(furnace, source)
    done = blends.bake(source, *FAST)
    assert done.returncode == 2, done.stderr
    assert blends.last_line(done) == (f"goral: error: {source} is 1028 bytes long as a full path, over Blender's "
                                      "1024-byte limit, so Blender cannot open it: move it (or rename a folder "
                                      "above it) so its path is shorter")
    assert not list(source.parent.glob("*_baked.blend"))


@pytest.mark.parametrize("flag, folder_bytes, name, message", [
    ("-o", 1010, "o.blend", "-o {path} is 1018 bytes long as a full path (the temporary name Goral writes it "
                            "under first makes {longest}), over Blender's 1024-byte limit, so Blender cannot save it"),
    ("-o", 1010, "o" * 44 + ".blend", "-o {path} is 1061 bytes long as a full path, over Blender's 1024-byte "
                                      "limit, so Blender cannot save it: give a path in a folder with a shorter path"),
    ("--report", 4040, "r" * 50 + ".json", "--report {path} is 4096 bytes long as a full path, over this file "
                                           "system's 4096-byte limit: give a path in a folder with a shorter path"),
    ("--report", 100, "r" * 256 + ".json", "--report {path}: the name rrrrrrrrrrrrrrrrrrrrrrrr… is 261 bytes, over "
                                           "this file system's 255-byte limit for a name: give a shorter one"),
])
def test_outputs_over_a_path_or_name_limit_are_refused_up_front(tmp_path, furnace, capsys, flag, folder_bytes,
                                                                name, message):
    folder = deep_folder(tmp_path / "x", folder_bytes) if folder_bytes > 1000 else tmp_path
    path = folder / name
    before = tree(tmp_path)
    code, line = goral(capsys, furnace, flag, path)
    longest = len(os.fsencode(folder)) + 1 + outputs.temporary_name_bytes(path)
    assert code == 2
    assert line.startswith("goral: error: " + message.format(path=path, longest=longest)), line
    assert tree(tmp_path) == before


@pytest.mark.parametrize("flag, example", [("-o", "baked.blend"), ("--render", "view.png"),
                                           ("--report", "report.json")])
def test_an_output_that_is_a_folder_says_so(tmp_path, furnace, capsys, monkeypatch, flag, example):
    (tmp_path / "out").mkdir()
    monkeypatch.chdir(tmp_path)
    before = tree(tmp_path)
    code, line = goral(capsys, furnace.name, flag, "out")
    assert (code, line) == (2, f"goral: error: {flag} out is a folder: name a file in it, e.g. out/{example}")
    assert tree(tmp_path) == before


# --- temporaries ---------------------------------------------------------------------------
def test_temporary_names_are_short_and_keep_the_suffix(tmp_path):
    final = tmp_path / ("v" * 250 + ".exr")
    made = outputs.temporary(final)
    assert made.parent == tmp_path and made.suffix == ".exr" and made.name.startswith(".goral-")
    assert len(made.name) < 48 and len(made.name) == outputs.temporary_name_bytes(final)
    (tmp_path / "renders" / "inner").mkdir(parents=True)
    (tmp_path / "inner-link").symlink_to("renders/inner")
    assert outputs.temporary(tmp_path / "inner-link" / ".." / "v.png").parent == tmp_path / "renders"


def test_every_output_gets_the_mode_a_new_file_gets_not_the_temporary_s_private_one(tmp_path):
    scene = tmp_path / "s.blend"
    shutil.copy(blends.SAMPLES / "furnace_box.blend", scene)
    done = blends.bake(scene, "-o", tmp_path / "o.blend", "--report", tmp_path / "r.json", "--render",
                       tmp_path / "v.png", "--resolution", "16x16", *FAST)
    assert done.returncode == 0, done.stderr
    plain = tmp_path / "plain"
    plain.write_text("")                                    # what this umask gives a new file
    modes = {name: (tmp_path / name).stat().st_mode & 0o777 for name in ("o.blend", "r.json", "v.png")}
    assert set(modes.values()) == {plain.stat().st_mode & 0o777}, modes


LEAVE = """
import os, signal, sys
from pathlib import Path
from goral.addon import outputs
made = outputs.temporary(Path(sys.argv[1]))
print("made", made, flush=True)
if sys.argv[2] == "kill":
    os.kill(os.getpid(), signal.SIGKILL)      # killed with its temporary on disk
sys.stdin.read()                              # a bake still running: until told
"""


def test_a_bake_sweeps_the_temporaries_of_killed_bakes_and_keeps_those_of_running_ones(tmp_path, furnace, capsys,
                                                                                       monkeypatch):
    dead = subprocess.run([sys.executable, "-c", LEAVE, tmp_path / "out.blend", "kill"], capture_output=True,
                          text=True, timeout=120)
    assert dead.returncode == -signal.SIGKILL
    stale = Path(next(line for line in dead.stdout.splitlines() if line.startswith("made "))[5:])
    running = subprocess.Popen([sys.executable, "-c", LEAVE, tmp_path / "view.png", "wait"], text=True,
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    try:
        live = Path(next(line for line in running.stdout if line.startswith("made "))[5:].strip())
        host, pid = stale.name.split("-")[1:3]
        elsewhere = "000000" if host != "000000" else "ffffff"
        others = [tmp_path / ".goral-notes.txt",                                     # not Goral's naming
                  tmp_path / f".goral-{elsewhere}-{pid}-abcdefgh.blend"]              # another machine's
        for path in others:
            path.write_text("not ours to remove")
        assert stale.is_file() and live.is_file() and stale.suffix == ".blend"
        monkeypatch.chdir(tmp_path)
        code, line = goral(capsys, furnace.name, "-o", "out.blend", "--render", "view.png", *FAST)
        assert code == 0, line
        assert not stale.exists() and live.is_file() and all(p.is_file() for p in others)
        assert {p.name for p in tmp_path.iterdir()} == {furnace.name, "out.blend", "view.png", live.name,
                                                        *(p.name for p in others)}
    finally:
        running.communicate("", timeout=60)


def test_outputs_module_needs_no_blender():
    source = Path(outputs.__file__).read_text()
    imported = {alias.name.split(".")[0] for node in ast.walk(ast.parse(source))
                if isinstance(node, (ast.Import, ast.ImportFrom)) for alias in node.names}
    imported |= {node.module.split(".")[0] for node in ast.walk(ast.parse(source))
                 if isinstance(node, ast.ImportFrom) and node.module}
    assert not imported & {"bpy", "mathutils", "bmesh"}


# --- any flags, any paths: the input and every other file stay as they were ----------------
CANDIDATES = ["furnace_box.blend", "link.blend", "FURNACE_BOX.blend", "out.blend", "view.png", "view.exr",
              "View.png", "old.png", "old-link.png", "old.json", "renders", "renders/a.png", "alias/view.png",
              "alias/furnace_box.blend", "alias/old.png", "new/r.json", "r.json", "r.txt", "inner-link/../a.png",
              "inner-link/v.png", "new/../view.png"]


@st.composite
def command_lines(draw):
    scene = draw(st.sampled_from(["furnace_box.blend", "link.blend", "alias/furnace_box.blend"]))
    output = draw(st.none() | st.sampled_from(CANDIDATES))
    renders = draw(st.lists(st.sampled_from(CANDIDATES), max_size=3))
    report = draw(st.none() | st.sampled_from(CANDIDATES))
    return scene, output, renders, report


def refused(scene: str, output, renders, report, folder: Path) -> bool:
    """The oracle: the folder's file system does not fold case (checked first), so a
    path is the same file as another exactly when their realpaths are equal."""
    if any(Path(r).suffix not in {".png", ".exr"} for r in renders):
        return True
    output = output or str(Path(scene).with_name(Path(scene).stem + "_baked.blend"))
    named = [output, *renders, *([report] if report else [])]
    real = [os.path.realpath(folder / p) for p in named]
    return (any(os.path.isdir(folder / p) for p in named) or len(set(real)) < len(real)
            or os.path.realpath(folder / scene) in real)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(command_lines())
def test_no_flags_and_paths_ever_change_a_file_they_do_not_name(capsys, command):
    scene, output, renders, report = command
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        if outputs.folding(folder).case:
            pytest.skip("the oracle compares names as a case-sensitive file system does")
        shutil.copy(blends.SAMPLES / "furnace_box.blend", folder / "furnace_box.blend")
        (folder / "link.blend").symlink_to("furnace_box.blend")
        (folder / "alias").symlink_to(".")
        (folder / "renders" / "inner").mkdir(parents=True)
        (folder / "inner-link").symlink_to("renders/inner")
        (folder / "old.png").write_text("an earlier render")
        (folder / "old.json").write_text("{}")
        (folder / "old-link.png").symlink_to("old.png")
        home = os.getcwd()
        os.chdir(folder)
        before = tree(folder)
        flags = [*(["-o", output] if output else []), *(a for r in renders for a in ("--render", r)),
                 *(["--report", report] if report else [])]
        expect_refusal = refused(scene, output, renders, report, folder)
        try:
            code, line = goral(capsys, scene, *flags, *FAST)
        finally:
            os.chdir(home)
        event(f"exit {code}")
        after = tree(folder)
        given = [output or str(Path(scene).with_name(Path(scene).stem + "_baked.blend")), *renders,
                 *([report] if report else [])]
        where = Path(os.path.realpath(folder))      # each output's folder as the OS resolves it, its name kept
        named = {str(Path(os.path.realpath(folder / Path(p).parent)).relative_to(where) / Path(p).name)
                 for p in given}
    assert after["furnace_box.blend"] == before["furnace_box.blend"]
    if code == 2:
        assert expect_refusal, line
        assert line.startswith("goral: error: ") and after == before
        return
    assert code == 0 and not expect_refusal, line
    assert all(after[p][0] == "file" for p in named)
    made = {p for p, v in after.items() if v == ("folder",) and p not in before
            and any(Path(p).name in Path(q).parts for q in given)}          # the folders of new/r.json
    written = named | made
    assert {p: v for p, v in after.items() if p not in written} == {p: v for p, v in before.items() if p not in written}
    assert not [p for p in after if Path(p).name.startswith(".goral-")]
