"""The limits of a check: how much each object's radiance and the render may change,
read from --tolerance and --image-tolerance. No numpy here: the command line's help
quotes the defaults without loading it."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

IMAGE_TESTS = ("pixels", "blocks")


@dataclass(frozen=True)
class Limits:
    """Relative limits of one quality preset: any band of an object's mean radiance, the
    render's mean change per pixel, and per block of an 8×8 grid."""

    objects: float
    pixels: float
    blocks: float


# The defaults, by the baseline's quality: about twice the largest change measured
# between bakes that differ only in their seed (bench/check_noise.py; docs/ci.md, "Default
# tolerances" has the figures), so that noise never fails a check. Fewer samples, more
# noise: draft renders one sample a pixel, and its objects vary by up to 5 %.
DEFAULTS = {"draft": Limits(objects=0.10, pixels=1.00, blocks=0.50),
            "medium": Limits(objects=0.06, pixels=0.08, blocks=0.04),
            "high": Limits(objects=0.015, pixels=0.08, blocks=0.03)}


@dataclass(frozen=True)
class Tolerances:
    """The limits asked for: every object's (``objects``), one object's own
    (``per_object``), the render's (``pixels``, ``blocks``); None takes the default of the
    baseline's quality (``resolved``)."""

    objects: float | None = None
    per_object: dict[str, float] = field(default_factory=dict)
    pixels: float | None = None
    blocks: float | None = None

    def resolved(self, quality: str) -> Tolerances:
        default = DEFAULTS[quality]
        return replace(self, **{key: getattr(default, key) for key in ("objects", "pixels", "blocks")
                                if getattr(self, key) is None})

    def of(self, name: str) -> float:
        return self.per_object.get(name, self.objects)


def defaults_text() -> str:
    """The defaults as --help states them."""
    return "; ".join(f"{quality}: {100 * limits.objects:g} %, pixels {100 * limits.pixels:g} %, "
                     f"blocks {100 * limits.blocks:g} %" for quality, limits in DEFAULTS.items())


def relative(text: str) -> float:
    """A relative limit: "0.02" or "2%"; ValueError for anything else."""
    number = float(text[:-1]) / 100 if text.endswith("%") else float(text)
    if not (math.isfinite(number) and number > 0):
        raise ValueError(f"a limit must be a positive number, like 0.02 or 2%, got {text!r}")
    return number


def tolerances(objects: list[tuple[str | None, float]], image: list[tuple[str, float]]) -> Tolerances:
    """From --tolerance (None: every object; a name: that object) and --image-tolerance
    (pixels, blocks) as given, the last of each winning."""
    every = [value for name, value in objects if name is None]
    return Tolerances(objects=every[-1] if every else None,
                      per_object={name: value for name, value in objects if name is not None},
                      **{name: value for name, value in image})


def object_limit(text: str) -> tuple[str | None, float]:
    """One --tolerance: "0.02" or "2%" for every object, "Floor=0.05" for one (the value
    follows the last "=": an object's name may hold one)."""
    name, _, value = text.rpartition("=")
    try:
        return name or None, relative(value)
    except ValueError:
        raise ValueError(f"--tolerance must look like 0.02, 2% or Floor=0.05, got {text!r}") from None


def image_limit(text: str) -> tuple[str, float]:
    """One --image-tolerance: "pixels=0.1" or "blocks=3%"."""
    name, _, value = text.partition("=")
    try:
        if name not in IMAGE_TESTS:
            raise ValueError(name)
        return name, relative(value)
    except ValueError:
        raise ValueError(f"--image-tolerance must look like pixels=0.1 or blocks=3%, got {text!r}") from None
