"""One benchmark run's full output as small JSON, with the command that made it (the
files docs/benchmarks.md cites live in docs/results/)."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def write(path: Path | None, script: str, argv: list[str] | None, **results) -> None:
    """Write ``results`` and the command line to ``path`` (nothing when it is None)."""
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    command = " ".join([f"bench/{script}", *(sys.argv[1:] if argv is None else argv)])
    path.write_text(json.dumps({"command": command, **results}, indent=1) + "\n")
