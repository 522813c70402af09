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
