"""What a bake prints: progress on stderr, and Blender's own lines kept out of a quiet bake.

Progress is a bar with percentage and ETA on a terminal, plain lines otherwise.
Progress, notes and warnings are advisory: a stream that stops taking them (``| head``
closed the pipe, ``2>/dev/full``) never stops the bake. The first failed write points
the stream's file descriptor at /dev/null, so neither later lines nor Python's flush at
exit fail again (no "Exception ignored … BrokenPipeError", no exit 120), and the bake
goes on silently; `say` still tries the original stream for the error line of a bake
that fails.

Blender's C code prints lines of its own to file descriptor 1, past ``sys.stdout``
("Read blend: …", "Info: Saved copy as …"); `quiet_stdout` keeps them out of a quiet
bake, passing on to stderr only those that report an error or a warning.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import sys
import tempfile
import time

STAGE_NAMES = {"form_factors": "form factors", "gather": "final gather", "render": "render"}


class ProgressPrinter:
    """Called as ``progress(stage, done, total)`` by the engine as jobs finish."""

    def __init__(self, stream=None, quiet: bool = False):
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.bar = _isatty(self.stream)
        self.lost: OSError | None = None      # why the stream stopped taking lines, once it did
        self._stage = None
        self._started = 0.0
        self._last_tenth = -1

    def __call__(self, stage: str, done: int, total: int) -> None:
        if self.quiet or total <= 0:
            return
        if stage != self._stage:
            self._stage, self._started, self._last_tenth = stage, time.monotonic(), -1
        fraction = done / total
        elapsed = time.monotonic() - self._started
        eta = elapsed / fraction - elapsed if fraction > 0 else float("nan")
        name = STAGE_NAMES.get(stage, stage)
        if self.bar:
            filled = int(30 * fraction)
            end = "\n" if done == total else ""
            self._write(f"\r{name:<13} [{'#' * filled}{'.' * (30 - filled)}] {100 * fraction:3.0f}% "
                        f"ETA {_clock(eta)}{end}")
        elif int(10 * fraction) > self._last_tenth:
            self._last_tenth = int(10 * fraction)
            self._write(f"{name}: {done}/{total} ({100 * fraction:.0f}%), ETA {_clock(eta)}\n")

    def note(self, message: str) -> None:
        """A one-line message (a stage that has no jobs, the plan, the summary)."""
        if not self.quiet:
            self._write(message + "\n")

    def warn(self, message: str) -> None:
        """A ``goral: warning:`` line, shown even when quiet."""
        self._write(f"goral: warning: {message}\n")

    def _write(self, text: str) -> None:
        if self.lost is None and self.stream is not None:
            self.lost = _write(self.stream, text)


def say(line: str) -> None:
    """One line on stderr that must be tried even after progress lost the stream (the
    error line of a failed bake); never raises."""
    fd = _lost_streams.get(2)
    if fd is None:
        if sys.stderr is not None:
            _write(sys.stderr, line + "\n")
        return
    try:
        os.write(fd, (line + "\n").encode(errors="replace"))
    except OSError:
        pass


# A lost stream's file descriptor: a copy of what it was (for `say`), by its number.
_lost_streams: dict[int, int] = {}


def _write(stream, text: str) -> OSError | None:
    """Write and flush ``text``; a failure is returned, and the stream sent to /dev/null."""
    try:
        stream.write(text)
        stream.flush()
        return None
    except OSError as error:
        _to_devnull(stream)
        return error


def _to_devnull(stream) -> None:
    """Point ``stream``'s file descriptor at /dev/null, keeping a copy of the old one.

    What the failed write left in the stream's buffer then goes nowhere, harmlessly,
    when Python flushes it at exit; Blender's own lines on that descriptor too."""
    try:
        fd = stream.fileno()
    except (OSError, ValueError, AttributeError):      # not a file (a StringIO in a test)
        return
    if fd in _lost_streams:
        return
    try:
        _lost_streams[fd] = os.dup(fd)
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, fd)
        os.close(devnull)
    except OSError:
        pass


STDOUT = 1
# Blender's own reports ("Error: …", "Warning: …") and its log's ("… | ERROR …").
_TROUBLE = re.compile(r"^(Error|Warning|ERROR|WARNING)\b|\|\s*(ERROR|WARNING|FATAL)\b")


@contextlib.contextmanager
def quiet_stdout(quiet: bool = True):
    """Within, what Blender prints to stdout is held back (when ``quiet``); its lines that
    report an error or a warning then go to stderr, so quiet never hides one."""
    if not quiet:
        yield
        return
    _flush_stdout()                             # what was printed before still shows
    try:
        saved = os.dup(STDOUT)
    except OSError:                             # no stdout at all (>&-): nothing to hold back
        yield
        return
    with tempfile.TemporaryFile() as held:
        try:
            os.dup2(held.fileno(), STDOUT)
            yield
        finally:
            _flush_stdout()                     # Blender's buffered lines land in ``held``, not later
            os.dup2(saved, STDOUT)
            os.close(saved)
            held.seek(0)
            trouble = [line for line in held.read().decode(errors="replace").splitlines()
                       if _TROUBLE.search(line)]
            if trouble and sys.stderr is not None:
                _write(sys.stderr, "".join(line + "\n" for line in trouble))


def _flush_stdout() -> None:
    """Flush Python's stdout and the C library's (Blender prints through both)."""
    with contextlib.suppress(AttributeError, OSError, ValueError):
        sys.stdout.flush()
    with contextlib.suppress(AttributeError, OSError, TypeError):
        ctypes.CDLL(None).fflush(None)


def _isatty(stream) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, OSError, ValueError):
        return False


def _clock(seconds: float) -> str:
    if seconds != seconds:  # NaN: nothing done yet
        return "--:--"
    minutes, secs = divmod(int(round(seconds)), 60)
    return f"{minutes // 60}:{minutes % 60:02d}:{secs:02d}" if minutes >= 60 else f"{minutes}:{secs:02d}"
