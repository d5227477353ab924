"""The outcome of one scored closed-loop run, and its failures as readable lines.

:class:`ClosedLoopRun` is what :func:`ebs_surrogate.closedloop.job.run_closed_loop_job` and
:func:`ebs_surrogate.closedloop.job.run_scenario` return; the CLI, ``summary.json`` and the JUnit
report (:mod:`ebs_surrogate.closedloop.junit`) all describe failures with :func:`limit_failures` and
:func:`baseline_failures`, e.g. ``t90 = 0.441 (limit <= 0.15)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .harness import ClosedLoopResult

__all__ = ["ClosedLoopRun", "limit_failures", "baseline_failures", "failure_lines"]


@dataclass
class ClosedLoopRun:
    """One scored scenario run.

    Attributes
    ----------
    document : dict
        What ``metrics.json`` holds: scenario, plant, controller, seed, ``completed``,
        ``message``, ``metrics``, ``limits``, ``baseline`` (``None``, or the file and its
        ``checks``) and ``passed``.
    result : ClosedLoopResult
        The samples.
    out_dir : Path or None
        Where the files were written.
    wall_time : float or None
        Wall time of the run in s (printed, not written: the files stay reproducible).
    plot_error : str or None
        Why ``response.png`` could not be drawn, in one line (the other files were written).
    """

    document: dict[str, Any]
    result: ClosedLoopResult
    out_dir: Path | None = None
    wall_time: float | None = None
    plot_error: str | None = None

    @property
    def scenario(self) -> str:
        """Scenario name."""
        return str(self.document["scenario"])

    @property
    def passed(self) -> bool:
        """Every limit (and the baseline comparison, if any) passed and the run completed."""
        return bool(self.document["passed"])

    @property
    def exit_code(self) -> int:
        """0 if :attr:`passed`, else 1."""
        return 0 if self.passed else 1

    def failures(self) -> list[str]:
        """One line per failed limit / baseline metric (see :func:`failure_lines`)."""
        return failure_lines(self.document)


def _fmt(value: Any) -> str:
    return "null" if value is None else f"{float(value):.6g}"


def limit_failures(doc: Mapping[str, Any]) -> list[str]:
    """``"t90 = 0.213 (limit <= 0.15)"`` for every failed limit of a run document."""
    out = []
    for name, lim in doc.get("limits", {}).items():
        if lim.get("pass"):
            continue
        band = " and ".join(
            f"{op} {bound:g}" for op, bound in ((">=", lim.get("min")), ("<=", lim.get("max")))
            if bound is not None
        )
        out.append(f"{name} = {_fmt(lim.get('value'))} (limit {band})")
    if not doc.get("completed", True):
        out.append(f"run did not complete: {doc.get('message')}")
    return out


def baseline_failures(doc: Mapping[str, Any]) -> list[str]:
    """``"t90 = 0.213 (baseline 0.086 +- 0.0043)"`` for every metric off its baseline."""
    base = doc.get("baseline")
    if not isinstance(base, dict):
        return []
    out = []
    for name, c in base.get("checks", {}).items():
        if not c.get("pass"):
            tol = "" if c.get("tolerance") is None else f" +- {c['tolerance']:.4g}"
            out.append(f"{name} = {_fmt(c.get('value'))} (baseline {_fmt(c.get('baseline'))}"
                       f"{tol})")
    return out


def failure_lines(doc: Mapping[str, Any]) -> list[str]:
    """Failed limits, then metrics off the baseline (prefixed ``baseline``), of a run document."""
    return limit_failures(doc) + [f"baseline {line}" for line in baseline_failures(doc)]
