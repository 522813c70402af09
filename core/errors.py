"""The one error hierarchy of Goral: what a user can act on, as opposed to bugs."""

from __future__ import annotations


class GoralError(Exception):
    """Something the user can fix; the message says what happened and what to do."""


class SceneError(GoralError):
    """The scene given to the engine cannot be baked as it is."""


class CacheError(GoralError):
    """The form-factor cache cannot be read or written."""


class FarmError(GoralError):
    """The farm could not run the bake's jobs."""


class FarmLost(FarmError):
    """The farm went away mid-bake: its scheduler, or every worker that runs this Goral."""


# A message names this many things at most; the rest are counted (a warning that listed
# 1,999 objects on one line was 24,076 characters long).
NAMED_AT_MOST = 5


def name_list(names, most: int = NAMED_AT_MOST) -> str:
    """Names for a one-line message, sorted: "A, B, C" or "A, B, C, D, E and 1,994 more"."""
    names = sorted(names)
    if len(names) <= most:
        return ", ".join(names)
    return f"{', '.join(names[:most])} and {len(names) - most:,} more"
