"""A local farm lives no longer than the process that started it: whatever ends a bake
(Ctrl-C once or twice, SIGTERM, SIGHUP, SIGKILL), its scheduler, its workers and the
folder holding its keys are gone soon after."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from goral.farm.local import LocalFarm

SCENE = Path(__file__).resolve().parents[2] / "sample_scenes" / "cornell_box.blend"
GONE_WITHIN = 30.0          # the bound; polled, never slept


def leftovers(pids: list[int], folder: Path, within: float = GONE_WITHIN) -> tuple[list[int], bool, float]:
    """Poll until none of ``pids`` runs and ``folder`` is gone, or ``within`` seconds
    pass: the pids still running, whether the folder is still there, the seconds it took."""
    started = time.monotonic()
    while True:
        alive = [pid for pid in pids if _running(pid)]
        if (not alive and not folder.exists()) or time.monotonic() - started > within:
            return alive, folder.exists(), time.monotonic() - started
        time.sleep(0.1)


def _running(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def clear_away(pids: list[int]) -> None:
    """What an old Goral left behind, so that one failing test does not slow the others."""
    for pid in pids:
        if _running(pid):
            os.kill(pid, signal.SIGKILL)


def wait_for_farm(bake: subprocess.Popen, scratch: Path, workers: int) -> tuple[list[psutil.Process], Path]:
    """The bake's farm once it runs: its scheduler and ``workers`` workers (children of the
    bake), and its folder with the keys in it."""
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and bake.poll() is None:
        children = [child for child in psutil.Process(bake.pid).children(recursive=True)
                    if " goral " in f" {' '.join(child.cmdline())} "]
        folders = list(scratch.glob("goral-farm-*"))
        if (len(children) == workers + 1 and len(folders) == 1 and (folders[0] / "scheduler-address").exists()
                and list(folders[0].glob("tls/*-key.pem"))):
            return children, folders[0]
        time.sleep(0.05)
    raise AssertionError(f"no farm of {workers} workers running (bake exit code {bake.poll()})")


# signal(s) sent to the bake, its exit code, and its last line (None: SIGKILL says nothing)
STOPS = {
    "SIGINT": ([signal.SIGINT], 130, "goral: error: interrupted"),
    "SIGTERM": ([signal.SIGTERM], 143, "goral: error: terminated (SIGTERM); nothing was written"),
    "SIGHUP": ([signal.SIGHUP], 129, "goral: error: hung up (SIGHUP); nothing was written"),
    "SIGINT twice": ([signal.SIGINT, signal.SIGINT], 130, "goral: error: interrupted"),
    "SIGKILL": ([signal.SIGKILL], -signal.SIGKILL, None),
}


@pytest.mark.parametrize("stop", list(STOPS))
def test_whatever_stops_a_bake_its_farm_and_keys_are_gone_soon_after(tmp_path, stop):
    """A bake with its own local farm of two workers, stopped during the form factors. Two
    Ctrl-C come 0.2 s apart, the second while the first one's clean-up runs; SIGKILL (the
    OOM killer) runs no clean-up at all, so the farm has to notice by itself."""
    signals, code, last = STOPS[stop]
    scratch, output = tmp_path / "tmp", tmp_path / "o.blend"
    scratch.mkdir()
    bake = subprocess.Popen([sys.executable, "-m", "goral", "bake", str(SCENE), "-o", str(output), "--workers", "2",
                             "--no-cache", "--patch-size", "0.03"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "TMPDIR": str(scratch)})
    pids = []
    try:
        seen = []
        for line in bake.stderr:
            seen.append(line)
            if line.startswith("form factors:"):
                break
        farm, folder = wait_for_farm(bake, scratch, workers=2)
        pids = [process.pid for process in farm]
        for index, signum in enumerate(signals):
            if index:
                time.sleep(0.2)
                assert bake.poll() is None, "the bake had ended before the second signal"
            bake.send_signal(signum)
        rest = bake.stderr.read()
        assert bake.wait(timeout=60) == code, "".join(seen) + rest
        alive, kept, took = leftovers(pids, folder)
        print(f"{stop}: farm and folder gone {took:.2f} s after the bake ended")
    finally:
        bake.kill()
        clear_away(pids)
    assert not alive, f"still running {GONE_WITHIN:.0f} s later: {alive}"
    assert not kept, f"{folder} and its keys are still there"
    assert not list(scratch.glob("goral-farm-*"))
    if last is not None:                # what a SIGKILLed Blender module leaves is its own (blender_*)
        assert list(scratch.iterdir()) == []
    assert not output.exists()
    if last is not None:
        lines = rest.strip().splitlines()
        assert lines[-1] == last and "Traceback" not in rest, rest
        assert sum(line.startswith("goral: error:") for line in lines) == 1, rest


OWNER = r'''
import sys, threading, time
from goral.farm.local import LocalFarm

started = []
starter = threading.Thread(target=lambda: started.append(LocalFarm(workers=2).__enter__()))
starter.start()
starter.join()                  # as the add-on does: started off the main thread, which is gone now
farm = started[0]
try:
    with farm.client() as client:
        client.wait_for_workers(2, timeout=60)
    print(farm.folder, *(process.pid for process in farm.processes), flush=True)
    time.sleep(600)
finally:
    farm.close()
'''


@pytest.mark.parametrize("stop", ["SIGKILL", "SIGINT twice"])
def test_a_local_farm_ends_with_the_process_that_owns_it(tmp_path, stop):
    """The farm outlives the thread that started it, and not its process: SIGKILL runs no
    clean-up, and a second Ctrl-C lands in the middle of LocalFarm.close."""
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    owner = subprocess.Popen([sys.executable, "-c", OWNER], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, env={**os.environ, "TMPDIR": str(scratch)})
    pids = []
    try:
        words = owner.stdout.readline().split()
        assert len(words) == 4, owner.stderr.read()
        folder, pids = Path(words[0]), [int(word) for word in words[1:]]
        assert folder.parent == scratch and list(folder.glob("tls/*-key.pem"))
        assert all(psutil.Process(pid).ppid() == owner.pid for pid in pids)
        time.sleep(1.0)
        assert all(_running(pid) for pid in pids), "the farm died with the thread that started it"
        if stop == "SIGKILL":
            owner.kill()
        else:
            owner.send_signal(signal.SIGINT)
            time.sleep(0.2)
            assert owner.poll() is None, "the owner had ended before the second Ctrl-C"
            owner.send_signal(signal.SIGINT)
        owner.wait(timeout=60)
        alive, kept, took = leftovers(pids, folder)
        print(f"{stop}: farm and folder gone {took:.2f} s after their owner")
    finally:
        owner.kill()
        clear_away(pids)
    assert not alive, f"still running {GONE_WITHIN:.0f} s later: {alive}"
    assert not kept, f"{folder} and its keys are still there"


def test_a_new_local_farm_removes_the_folders_of_farms_whose_owner_is_dead(tmp_path, monkeypatch):
    """The backstop for a farm killed with its owner (SIGKILL to the whole process group):
    the next LocalFarm removes its folder. Folders of live owners, folders it cannot tell
    the owner of, and the logs a failed farm kept, stay."""
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    folders = {name: tmp_path / f"goral-farm-{name}" for name in ("dead", "reused", "alive", "unknown", "other")}
    for folder in folders.values():
        folder.mkdir(mode=0o700)
        (folder / "tls").mkdir()
        (folder / "tls" / "ca-key.pem").write_text("secret")
    me = psutil.Process()
    owners = {"dead": f"{dead.pid} {me.create_time()}", "reused": f"{os.getpid()} {me.create_time() - 100}",
              "alive": f"{os.getpid()} {me.create_time()}", "other": f"{dead.pid} {me.create_time()}"}
    for name, text in owners.items():
        host = "elsewhere" if name == "other" else socket.gethostname()
        (folders[name] / "owner").write_text(f"{text} {host}\n")
    farm = LocalFarm(workers=1)
    try:
        assert farm.folder.parent == tmp_path
        assert (farm.folder / "owner").read_text().split() == [str(os.getpid()), str(me.create_time()),
                                                               socket.gethostname()]
    finally:
        farm.close()
    assert sorted(path.name for path in tmp_path.iterdir()) == ["goral-farm-alive", "goral-farm-other",
                                                                "goral-farm-unknown"]
