"""A check as a JUnit XML report: one testcase per object and one for the render, in
the shape GitHub Actions' test reporters, GitLab (artifacts:reports:junit) and Jenkins'
JUnit plugin read.

``<testsuites tests failures errors time>`` holds one ``<testsuite name tests failures
errors skipped time>`` per checked scene, whose ``<testcase classname name time>`` elements
carry a ``<failure message type>`` when they drifted. Patches and rays, which never fail,
are the suite's ``<properties>``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

from .drift import Measure, table


def report(scene: str, measures: list[Measure], seconds: float, properties: dict[str, str]) -> ET.ElementTree:
    """The JUnit tree of one scene's check; ``scene`` names the suite (the .blend's stem)."""
    by_test: dict[str, list[Measure]] = {}
    for m in measures:
        by_test.setdefault(m.test, []).append(m)
    failures = sum(any(m.drifted for m in found) for found in by_test.values())
    counts = {"tests": str(len(by_test)), "failures": str(failures), "errors": "0"}
    root = ET.Element("testsuites", name="goral check", **counts, time=f"{seconds:.3f}")
    suite = ET.SubElement(root, "testsuite", name=scene, **counts, skipped="0", time=f"{seconds:.3f}")
    listed = ET.SubElement(suite, "properties")
    for name, value in properties.items():
        ET.SubElement(listed, "property", name=name, value=value)
    for test, found in by_test.items():
        # The bake is one for all objects: its time is the suite's, not shared out.
        case = ET.SubElement(suite, "testcase", classname=f"goral.check.{scene}", name=test, time="0")
        drifted = [m for m in found if m.drifted]
        if drifted:
            failure = ET.SubElement(case, "failure", message=message(drifted), type="drift")
            failure.text = table(found)
    ET.indent(root)
    return ET.ElementTree(root)


def message(drifted: list[Measure]) -> str:
    """One line: what drifted, by how much, against which limit."""
    parts = [f"{m.band} {m.change_text} (limit {100 * m.limit:.3g} %)" for m in drifted]
    return f"{drifted[0].test} drifted: {', '.join(parts)}"


def write(path: Path, tree: ET.ElementTree) -> None:
    tree.write(path, encoding="utf-8", xml_declaration=True)
