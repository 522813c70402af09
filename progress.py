"""Progress of a bake on stderr: a bar with percentage and ETA on a terminal, plain lines otherwise."""

from __future__ import annotations

import sys
import time

STAGE_NAMES = {"form_factors": "form factors", "gather": "final gather", "render": "render"}


class ProgressPrinter:
    """Called as ``progress(stage, done, total)`` by the engine as jobs finish."""

    def __init__(self, stream=None, quiet: bool = False):
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.bar = hasattr(self.stream, "isatty") and self.stream.isatty()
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
            self.stream.write(f"\r{name:<13} [{'#' * filled}{'.' * (30 - filled)}] {100 * fraction:3.0f}% "
                              f"ETA {_clock(eta)}{end}")
            self.stream.flush()
        elif int(10 * fraction) > self._last_tenth:
            self._last_tenth = int(10 * fraction)
            self.stream.write(f"{name}: {done}/{total} ({100 * fraction:.0f}%), ETA {_clock(eta)}\n")

    def note(self, message: str) -> None:
        """A one-line message (a stage that has no jobs, a warning)."""
        if not self.quiet:
            self.stream.write(message + "\n")


def _clock(seconds: float) -> str:
    if seconds != seconds:  # NaN: nothing done yet
        return "--:--"
    minutes, secs = divmod(int(round(seconds)), 60)
    return f"{minutes // 60}:{minutes % 60:02d}:{secs:02d}" if minutes >= 60 else f"{minutes}:{secs:02d}"
