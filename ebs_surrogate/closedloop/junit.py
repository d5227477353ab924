"""JUnit XML report of a closed-loop suite, written with junitparser (its ``xunit2`` flavour).

The ``xunit2`` flavour follows the JUnit 10 schema of the Jenkins xUnit plugin, which pytest,
Maven Surefire and most CI servers read.  One ``<testsuite>`` per suite run, with the plant,
controller, seed and baseline as properties; in it one ``<testcase>`` per scenario
(``classname`` ``closed_loop.<plant>``) and, when a baseline is compared, one more named
``<scenario> [baseline]``.  A failed limit or baseline metric becomes a ``<failure>`` whose
message names each metric, its value and its bound; a run that could not complete (a plant or
controller FMU step failed) becomes an ``<error>``.  ``time`` is the wall time of the run in s
(rounded to ms); it is the only part of the file that changes between identical runs.
"""

from __future__ import annotations

import io
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..fileio import atomic_write_bytes
from .runresult import baseline_failures, limit_failures

__all__ = ["junit_report", "write_junit"]


def _classname(plant: str) -> str:
    stem = Path(plant).stem if plant != "physics" else plant
    return "closed_loop." + (re.sub(r"[^\w]+", "_", stem) or "plant")


def junit_report(runs: Sequence[Mapping[str, Any]], *, suite_name: str,
                 properties: Mapping[str, Any], times: Sequence[float] | None = None) -> bytes:
    """The JUnit XML document (UTF-8 bytes) of a suite.

    Parameters
    ----------
    runs : sequence of mapping
        Run documents (``ClosedLoopRun.document``), in suite order.
    suite_name : str
        ``<testsuite name>``.
    properties : mapping
        Written as ``<property>`` elements (values as strings; ``None`` skipped).
    times : sequence of float, optional
        Wall time of each run (s).
    """
    from junitparser import Error, Failure
    from junitparser.xunit2 import JUnitXml, TestCase, TestSuite

    suite = TestSuite(suite_name)
    for key, value in properties.items():
        if value is not None:
            suite.add_property(str(key), str(value))
    for i, doc in enumerate(runs):
        t = round(float(times[i]), 3) if times is not None else 0.0
        name = str(doc["scenario"])
        classname = _classname(str(doc.get("plant", "plant")))
        case = TestCase(name, classname=classname, time=t)
        lines = limit_failures(doc)
        if not doc.get("completed", True):
            err = Error(f"run did not complete: {doc.get('message')}", "incomplete")
            err.text = "\n".join(lines)
            case.result = [err]
        elif lines:
            fail = Failure(f"{len(lines)} limit(s) failed: " + "; ".join(lines), "limits")
            fail.text = "\n".join(lines)
            case.result = [fail]
        suite.add_testcase(case)
        base = doc.get("baseline")
        if isinstance(base, dict) and "checks" in base:
            bcase = TestCase(f"{name} [baseline]", classname=classname, time=0.0)
            blines = baseline_failures(doc)
            if blines:
                fail = Failure(f"{len(blines)} metric(s) off the baseline {base.get('file')}: "
                               + "; ".join(blines), "baseline")
                fail.text = "\n".join(blines)
                bcase.result = [fail]
            suite.add_testcase(bcase)
    xml = JUnitXml("ebs-surrogate")
    xml.add_testsuite(suite)
    xml.update_statistics()
    buf = io.BytesIO()
    xml.write(buf, pretty=True)
    return buf.getvalue()


def write_junit(path: str | Path, runs: Sequence[Mapping[str, Any]], *, suite_name: str,
                properties: Mapping[str, Any], times: Sequence[float] | None = None) -> None:
    """Write :func:`junit_report` atomically to ``path``."""
    atomic_write_bytes(path, junit_report(runs, suite_name=suite_name, properties=properties,
                                          times=times))
