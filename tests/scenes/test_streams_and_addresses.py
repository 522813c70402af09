"""`python -m goral bake` when its output streams fail or stay quiet, and with farm
addresses it cannot use: a lost stderr never loses a bake, --quiet is quiet, and a bad
--scheduler or --tls-dir is refused before any work."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import bpy
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # importlib mode: find the helpers
import blends  # noqa: E402

FAST = ["--patch-size", "0.25", "--no-cache", "--workers", "0"]


@pytest.fixture()
def furnace(tmp_path) -> Path:
    copy = tmp_path / "furnace_box.blend"
    shutil.copy(blends.SAMPLES / "furnace_box.blend", copy)
    return copy


def command(*args) -> list[str]:
    return [sys.executable, "-m", "goral", "bake", *map(str, args)]


# --- a lost stderr ---------------------------------------------------------------


def test_stderr_closed_after_two_lines_as_by_head_loses_the_progress_not_the_bake(tmp_path, furnace):
    """``goral bake s.blend 2>&1 | head -2``: the lines after the second meet a closed pipe."""
    output = tmp_path / "out.blend"
    child = subprocess.Popen(command(furnace, *FAST, "-o", output), stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE)
    try:
        first = [child.stderr.readline(), child.stderr.readline()]
        child.stderr.close()
        # The .blend is moved into place before the last line ("baked …") is written: not
        # there yet means that line, at least, went to the closed pipe.
        written_before_the_close = output.exists()
        code = child.wait(timeout=300)
    finally:
        child.kill()
    assert first[0].startswith(b"export: ") and first[1], first
    assert not written_before_the_close
    assert code == 0                          # not 1 (BrokenPipeError), nor 120 (its flush at exit)
    assert output.is_file() and not list(tmp_path.glob(".*"))


def test_stderr_on_a_full_device_loses_every_line_and_no_bake(tmp_path, furnace):
    """``2>/dev/full``: every write to stderr fails with ENOSPC."""
    full = os.open("/dev/full", os.O_WRONLY)
    try:
        with pytest.raises(OSError, match="No space left"):
            os.write(full, b"x\n")
    finally:
        os.close(full)
    output = tmp_path / "out.blend"
    with open("/dev/full", "w") as full:
        done = subprocess.run(command(furnace, *FAST, "-o", output, "--report", tmp_path / "r.json"),
                              stdout=subprocess.DEVNULL, stderr=full, timeout=300)
    assert done.returncode == 0
    assert output.is_file() and blends.report(tmp_path / "r.json")["patches"] > 0


def test_a_failed_bake_with_stderr_on_a_full_device_still_exits_with_its_own_code(tmp_path, furnace):
    """The error line is tried, fails too, and the exit code is still the failure's (3: the
    farm), not a traceback's (1)."""
    with open("/dev/full", "w") as full:
        done = subprocess.run(command(furnace, "--patch-size", "0.25", "--no-cache", "-o", tmp_path / "out.blend",
                                      "--scheduler", "tcp://127.0.0.1:9", "--timeout", "2"),
                              stdout=subprocess.DEVNULL, stderr=full, timeout=300)
    assert done.returncode == 3
    assert not (tmp_path / "out.blend").exists()


LATER_PRINT = """
import sys
from goral.progress import ProgressPrinter
progress = ProgressPrinter()
progress.note("the first line, lost")
print("any code's later line", file=sys.stderr)     # Dask's, a traceback's: goes nowhere, never raises
sys.stderr.write("and a partial line Python flushes at exit")
raise SystemExit(0 if progress.lost is not None else 5)
"""


def test_once_progress_lost_stderr_no_later_write_to_it_fails():
    with open("/dev/full", "w") as full:
        done = subprocess.run([sys.executable, "-c", LATER_PRINT], stderr=full, timeout=60)
    assert done.returncode == 0      # not 1 (the print's OSError), 120 (the flush at exit), 5 (nothing lost)


# --- --quiet -------------------------------------------------------------------


def test_quiet_keeps_blenders_own_lines_out_of_stdout_too(tmp_path, furnace):
    """Blender prints them from C, on file descriptor 1. (This process imported bpy, which
    set $OCIO for its children: theirs print "Using config from OCIO: …" too.)"""
    loud = blends.bake(furnace, *FAST, "-o", tmp_path / "loud.blend")
    assert loud.returncode == 0, loud.stderr
    assert "Read blend:" in loud.stdout and "Saved copy as" in loud.stdout, loud.stdout   # Blender's, on fd 1
    assert "export: " in loud.stderr
    quiet = blends.bake(furnace, *FAST, "-o", tmp_path / "quiet.blend", "--quiet")
    assert quiet.returncode == 0, quiet.stderr
    assert quiet.stdout == "" and quiet.stderr == ""
    assert (tmp_path / "quiet.blend").is_file()


def test_quiet_passes_on_blenders_errors(tmp_path, furnace):
    """A colour configuration Blender cannot read is reported on its stdout, at bpy's
    import: quiet moves it to stderr (and Goral refuses the bake, naming $OCIO)."""
    done = subprocess.run(command(furnace, *FAST, "-o", tmp_path / "out.blend", "--quiet"), capture_output=True,
                          text=True, timeout=300, env=dict(os.environ, OCIO=str(tmp_path / "missing.ocio")))
    assert done.stdout == ""
    assert "| ERROR Failed to load config from OCIO" in done.stderr, done.stderr
    assert done.returncode == 2 and "OCIO" in blends.last_line(done), done.stderr


def test_quiet_still_shows_an_error(tmp_path):
    broken = tmp_path / "broken.blend"
    broken.write_bytes(b"BLENDER-v405" + b"\0" * 100)
    done = blends.bake(broken, "--quiet", "--workers", "0")
    assert done.returncode == 2
    assert blends.last_line(done).startswith(f"goral: error: {broken} is not a .blend Blender can open")


# --- farm addresses, before any work ---------------------------------------------


@pytest.fixture(scope="module")
def certificates(tmp_path_factory) -> dict[str, Path]:
    """A farm's certificate folder, and a copy of it without the client's certificate."""
    from goral.farm.certs import write_farm_certificates

    folder = tmp_path_factory.mktemp("certificates")
    write_farm_certificates(folder / "farm-tls", hosts=("127.0.0.1",), days=2)
    shutil.copytree(folder / "farm-tls", folder / "no-client")
    (folder / "no-client" / "client.pem").unlink()
    return {"CERTS": folder / "farm-tls", "NO_CLIENT": folder / "no-client"}


BAD_FARMS = {   # flags (CERTS, NO_CLIENT: the folders above), and how the one error line starts
    "no port number": (["--scheduler", "tcp://host:port"],
                       "--scheduler tcp://host:port: the port 'port' is not a number"),
    "inproc": (["--scheduler", "inproc://10.0.0.2/1/1"],
               "--scheduler inproc://10.0.0.2/1/1: Goral bakes on tls:// or tcp://"),
    "tls without certificates": (["--scheduler", "tls://127.0.0.1:8786"],
                                 "--scheduler tls://127.0.0.1:8786 speaks TLS"),
    "certificates with tcp": (["--scheduler", "tcp://127.0.0.1:8786", "--tls-dir", "CERTS"],
                              "--tls-dir CERTS is for TLS, but --scheduler tcp://127.0.0.1:8786 is plain TCP"),
    "tcp beyond this machine": (["--scheduler", "tcp://192.0.2.1:8786"],
                                "--scheduler tcp://192.0.2.1:8786: refusing plain TCP"),
    "no client certificate": (["--scheduler", "tls://127.0.0.1:8786", "--tls-dir", "NO_CLIENT"],
                              "--tls-dir NO_CLIENT: no client.pem"),
    "certificates without a scheduler": (["--tls-dir", "CERTS"],
                                         "--tls-dir CERTS is for a remote farm's certificates, and no --scheduler"),
}


@pytest.mark.parametrize("case", BAD_FARMS)
def test_a_bad_scheduler_or_tls_dir_is_exit_2_with_one_line_before_any_work(tmp_path, furnace, certificates, case):
    flags, says = BAD_FARMS[case]
    flags = [str(certificates.get(flag, flag)) for flag in flags]
    for name, folder in certificates.items():
        says = says.replace(name, str(folder))
    output = tmp_path / "out.blend"
    started = time.monotonic()
    # --timeout 5 bounds what the old code did: contact the farm mid-bake.
    done = blends.bake(furnace, *flags, "--timeout", "5", "--no-cache", "-o", output, timeout=300)
    seconds = time.monotonic() - started
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and lines[0].startswith(f"goral: error: {says}"), done.stderr
    assert "export" not in done.stderr and "Read blend" not in done.stdout    # the .blend was never opened
    assert not output.exists() and not list(tmp_path.glob(".*"))
    assert seconds < 30, seconds             # imports, not a bake (1-4 s here)


def test_the_add_on_test_connection_refuses_the_same_addresses_in_its_own_words(tmp_path):
    from goral.addon import preferences

    bpy.ops.preferences.addon_enable(module="goral")
    try:
        prefs = preferences.get()
        prefs.farm = "REMOTE"
        for address, folder, says in [
                ("tcp://host:port", "", "Scheduler 'tcp://host:port': the port 'port' is not a number"),
                ("tls://127.0.0.1:8786", "", "set Certificates to the farm's folder"),
                ("tcp://127.0.0.1:8786", str(tmp_path), f"Certificates '{tmp_path}' is for TLS")]:
            prefs.scheduler, prefs.tls_dir = address, folder
            with pytest.raises(RuntimeError) as caught:
                bpy.ops.goral.test_farm()
            assert says in str(caught.value) and "--" not in str(caught.value), str(caught.value)
        prefs.farm, prefs.scheduler, prefs.tls_dir = "HERE", "", ""
    finally:
        bpy.ops.preferences.addon_disable(module="goral")
