"""Test-session settings shared by every test directory."""

import os
import sys

_status = {"code": 0}


def pytest_sessionfinish(session, exitstatus):
    _status["code"] = int(exitstatus)


def pytest_unconfigure(config):
    """Blender 4.5's bpy module can hang at interpreter exit once a session has baked a few
    times (its leak report prints, then every thread waits on a lock; 5.x exits cleanly).
    Measured here with tests/addon/test_operators.py on bpy 4.5.18, each test alone exiting
    and all of them together never. The results are in by now: leave without Python's exit
    handlers there, with pytest's own status."""
    bpy = sys.modules.get("bpy")
    if bpy is not None and bpy.app.version < (5, 0, 0):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_status["code"])
