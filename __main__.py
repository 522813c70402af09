"""Entry point of ``python -m goral``."""

from .cli import main

raise SystemExit(main())
