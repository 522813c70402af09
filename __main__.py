"""Entry point of ``python -m goral``."""

import sys

from .cli import leave, main

code = main()
if "bpy" in sys.modules:
    leave(code)
raise SystemExit(code)
