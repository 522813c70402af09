"""``goral check``: bake a .blend with its baseline's settings, by `goral bake`'s own code
(headless.bake_file), and measure what drifted; or, with --update, write the baseline.

Everything that can be refused is refused before anything is written: the baseline, the
limits, the outputs' paths before the bake; a baseline of other objects after it, before
the JUnit report and the diff image, which are written last, together.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import GoralError, name_list
from ..core.check import baseline as baselines
from ..core.check import drift, heatmap, junit
from ..core.check.tolerances import Tolerances
from .headless import BakeOptions, bake_file
from .outputs import Output, UsageError, identity, move_into_place, prepare, temporary

# The heat map's scale: a pixel this many times the mean per-pixel limit shows at the top
# of the ramp, so one pixel's noise reads dark and a changed region bright.
HEAT_TOP = 2.0


@dataclass
class CheckOptions:
    """What ``goral check`` was asked to do (see its --help)."""

    scene: Path
    baseline: Path
    update: bool = False
    given: dict = field(default_factory=dict)    # bake settings given as flags (None: not given)
    render: bool = True                          # --update: write a render beside the baseline
    limits: Tolerances = field(default_factory=Tolerances)
    junit: Path | None = None
    diff: Path | None = None


@dataclass
class Outcome:
    """A check's result: the bake's report, and what was measured against the baseline."""

    report: dict
    measures: list[drift.Measure] = field(default_factory=list)
    before: dict = field(default_factory=dict)       # the baseline's patches and rays
    render: Path | None = None                       # --update: the render written

    @property
    def drifted(self) -> bool:
        return any(m.drifted for m in self.measures)

    def lines(self) -> list[str]:
        """What the command prints: the drifted (or, when none, the nearest its limit)
        measures as a table, the patches and rays, and a verdict."""
        worst = drift.worst_of_each(self.measures)
        drifted = [m for m in self.measures if m.drifted]
        shown = drifted or [max(worst.values(), key=lambda m: m.closeness)]
        failed = [test for test, m in worst.items() if m.drifted]
        info = ", ".join(f"{key} {self.before[key]:,} → {self.report[key]:,}" for key in ("patches", "rays")
                         if isinstance(self.before.get(key), int))
        verdict = (f"drifted: {len(failed)} of {len(worst)} tests ({name_list(failed)})" if failed else
                   f"within tolerance: {len(worst)} tests; the nearest its limit is shown")
        return [drift.table(shown), *([f"{info} (information only)"] if info else []), verdict]


def check_file(options: CheckOptions, running: dict, progress=None, warn=print,
               started: float | None = None) -> Outcome:
    """Check (or, with ``update``, write) one baseline; ``running`` holds the BakeOptions
    fields of where the bake runs (cache, farm, quiet). UsageError for bad inputs."""
    if options.update:
        return _update(options, running, progress, warn, started)
    baseline = baselines.read(options.baseline)
    _check_request(options, baseline)
    _check_outputs(options, baseline)
    settings = baselines.repeat_settings(baseline, options.given.get("seed"))
    limits = options.limits.resolved(settings["quality"])
    with tempfile.TemporaryDirectory(prefix="goral-check-") as scratch:
        render = Path(scratch, "render.exr") if baseline.render is not None else None
        bake = BakeOptions(input=options.scene, output=Path(scratch, "check.blend"), renders=[render] if render else [],
                           **settings, **running)
        report = bake_file(bake, progress=progress, warn=warn, started=started)
        image = baselines.read_exr(render) if render else None
    after = {name: np.asarray(values["mean_radiance"], float) for name, values in report["objects"].items()}
    _check_same_objects(baseline, after)
    outcome = Outcome(report, drift.compare_objects(baseline.objects, after, limits),
                      {key: baseline.report.get(key) for key in ("patches", "rays")})
    renders = None
    if image is not None:
        old = baselines.read_exr(baseline.render)
        measures, change = drift.compare_renders(old, image, limits)
        outcome.measures += measures
        renders = (old, image, change)
    _write(outcome, options, renders, HEAT_TOP * limits.pixels)
    return outcome


def _check_request(options: CheckOptions, baseline: baselines.Baseline) -> None:
    """Refuse what this baseline cannot answer: limits of objects it does not hold, bake
    settings other than the seed (they would make another bake), a diff without renders."""
    unknown = set(options.limits.per_object) - set(baseline.objects)
    if unknown:
        raise UsageError(f"--tolerance names {name_list(unknown)}, which the baseline {options.baseline} does not "
                         f"hold (its objects: {name_list(baseline.objects)}): check the spelling")
    given = [key for key, value in options.given.items() if value is not None and key != "seed"]
    if given:
        flags = ", ".join(f"--{key.replace('_', '-')}" for key in given)
        raise UsageError(f"{flags}: a check bakes with the baseline's settings; drop {flags}, or give --update "
                         "to write a new baseline with them")
    if not options.render:
        raise UsageError("--no-render is for --update (a baseline without a render); a check renders when its "
                         "baseline has a render: drop --no-render")
    if options.diff is not None and baseline.render is None:
        raise UsageError(f"--diff {options.diff}: the baseline {options.baseline} lists no .exr render to compare; "
                         "drop --diff, or write a baseline with a render (--update)")


def _update(options: CheckOptions, running: dict, progress, warn, started) -> Outcome:
    """Bake with the old baseline's settings (if there is one) under the flags given, and
    write its report and render beside it, as `goral bake --report --render` would."""
    if options.junit is not None or options.diff is not None:
        raise UsageError("--junit and --diff report a comparison, and --update writes a baseline instead: "
                         "drop them, or drop --update")
    old = None
    if options.baseline.exists():
        try:
            old = baselines.read(options.baseline)
        except GoralError as error:         # replaced anyway: what it said is lost, and said so
            warn(f"{error}; so the new baseline takes bake's defaults and the flags given")
    settings = baselines.bake_settings(old, options.given)
    render = options.baseline.with_suffix(".exr") if options.render else None
    with tempfile.TemporaryDirectory(prefix="goral-check-") as scratch:
        bake = BakeOptions(input=options.scene, output=Path(scratch, "update.blend"),
                           renders=[render] if render else [], report=options.baseline, **settings, **running)
        report = bake_file(bake, progress=progress, warn=warn, started=started)
    return Outcome(report, render=render)


def _check_outputs(options: CheckOptions, baseline: baselines.Baseline) -> None:
    """The JUnit report and the diff image: writable, and none of them an input."""
    if options.diff is not None and options.diff.suffix.lower() != ".png":
        raise UsageError(f"--diff {options.diff}: the diff image is a PNG; give a path ending in .png")
    outputs = [Output(flag, path) for flag, path in (("--junit", options.junit), ("--diff", options.diff)) if path]
    prepare(options.scene, outputs)
    inputs = [path for path in (baseline.path, baseline.render) if path is not None]
    for output in outputs:
        for path in inputs:
            if identity(output.path) == identity(path):
                raise UsageError(f"{output} is {path}, which the check reads: give the output another path")


def _check_same_objects(baseline: baselines.Baseline, after: dict) -> None:
    """A baseline of other objects is of another scene, or of this one before objects came
    or went: no comparison says anything then."""
    missing, new = set(baseline.objects) - set(after), set(after) - set(baseline.objects)
    if missing or new:
        parts = ([f"the scene has no {name_list(missing)}, which the baseline holds"] if missing else []) + \
                ([f"the baseline has no {name_list(new)}, which the scene holds"] if new else [])
        raise UsageError(f"baseline {baseline.path} is not of this scene's objects: {'; '.join(parts)}: give "
                         f"this scene's baseline, or {baselines.update_hint(baseline.path)}")


def _write(outcome: Outcome, options: CheckOptions, renders, heat_top: float) -> None:
    """The JUnit report and the diff image under temporary names, then both moved into
    place. ``renders``: the baseline's, the new one and their per-pixel change, or None;
    ``heat_top``: the change at the top of the heat map's ramp."""
    staged: list[tuple[Path, Path]] = []
    try:
        if options.junit is not None:
            staged.append((temporary(options.junit), options.junit))
            seconds = sum(outcome.report["stages"].values())
            junit.write(staged[-1][0], junit.report(options.scene.stem, outcome.measures, seconds,
                                                    _properties(outcome)))
        if options.diff is not None and renders is not None:
            staged.append((temporary(options.diff), options.diff))
            heatmap.write(staged[-1][0], *renders, heat_top)
        move_into_place(staged)
    finally:
        for path, _ in staged:
            path.unlink(missing_ok=True)


def _properties(outcome: Outcome) -> dict[str, str]:
    return {f"{key} (information only)": f"{outcome.before.get(key)} -> {outcome.report.get(key)}"
            for key in ("patches", "rays")}
