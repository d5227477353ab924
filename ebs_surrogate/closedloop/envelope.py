"""The envelope grid of ``ebs-surrogate fidelity`` and the score of one grid cell.

:class:`EnvelopeGrid` lists the closed-loop cases (steps and releases between held levels,
ramps at several rates; :data:`FULL_GRID`, :data:`COARSE_GRID`, :data:`DENSE_GRID`, :data:`GRIDS` by
``--grid`` name), :func:`compare_cell` scores one cell on both plants and :func:`cell_misses`
names the per-cell bounds of :data:`ENVELOPE_TARGETS` a step cell misses.  The runs themselves
are :func:`ebs_surrogate.closedloop.fidelity.run_fidelity`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..units import SAMPLE_TIME
from .job import evaluate
from .loop_result import ClosedLoopResult
from .scenario_model import Scenario

__all__ = ["EnvelopeGrid", "held_step", "FULL_GRID", "COARSE_GRID", "DENSE_GRID", "GRIDS",
           "ENVELOPE_TARGETS", "compare_cell", "cell_misses"]


#: Envelope targets: fraction of step cells within t90 ±10 % and overshoot ±2 points, the
#: lowest pressure any surrogate run may reach (bar), and the per-cell bounds.
ENVELOPE_TARGETS: dict[str, float] = {
    "cells_within_fraction": 0.95,
    "min_pressure_bar": -1.0,
    "t90_rel": 0.10,
    "overshoot_pp": 2.0,
}


def held_step(a: float, b: float, *, lead: float, held_for: float, noise_rms: float,
              sample_time: float = SAMPLE_TIME) -> Scenario:
    """A step from ``a`` (held ``lead`` s) to ``b`` bar, held ``held_for`` s and scored from the
    step on: ``held_<a>_to_<b>`` (the held steps of ``fidelity`` and of ``train``'s check)."""
    return Scenario(name=f"held_{a:g}_to_{b:g}", description=f"{a:g} -> {b:g} bar, held "
                    f"{held_for:g} s", duration=lead + held_for, sample_time=sample_time,
                    kind="step", reference={"initial": a, "final": b, "t_step": lead},
                    noise_rms=noise_rms, eval_start=lead)


@dataclass(frozen=True)
class EnvelopeGrid:
    """Closed-loop cases of the envelope grid (pressures in bar, rates in bar/s, times in s).

    Step cells: every pair ``(a, b)`` with ``a`` in ``step_from``, ``b`` in ``step_to`` and
    ``a != b`` (``b < a`` is a release): the demand holds ``a`` for ``hold`` (the plant starts at
    rest and settles there), steps to ``b`` and is scored over the ``after`` seconds that follow.
    Ramp cells: ``ramp_low -> ramp_high`` (apply) and back (release, after a hold) at each rate.
    Held steps: from each level of ``held_from`` (held ``hold``) to ``held_to``, held
    ``held_for`` seconds and scored like a scenario over all of them: the grid's cells score
    0.5 s after each step and cannot see a surrogate whose pressure falls while a demand at the
    top of the range is held.
    """

    step_from: tuple[float, ...] = (0.0, 20.0, 50.0, 100.0, 150.0)
    step_to: tuple[float, ...] = (10.0, 30.0, 60.0, 100.0, 140.0, 180.0)
    ramp_rates: tuple[float, ...] = (100.0, 300.0, 1000.0, 3000.0)
    ramp_low: float = 0.0
    ramp_high: float = 150.0
    hold: float = 0.5
    after: float = 0.5
    noise_rms: float = 0.3
    sample_time: float = SAMPLE_TIME
    held_from: tuple[float, ...] = (0.0, 100.0)
    held_to: float = 200.0
    held_for: float = 3.0

    def held_scenarios(self) -> list[Scenario]:
        """The held steps, as scenarios named ``held_<from>_to_<to>``."""
        return [held_step(a, self.held_to, lead=self.hold, held_for=self.held_for,
                          noise_rms=self.noise_rms, sample_time=self.sample_time)
                for a in self.held_from]

    def step_cells(self) -> list[tuple[float, float]]:
        """The ``(from, to)`` pairs, row by row."""
        return [(a, b) for a in self.step_from for b in self.step_to if a != b]

    def scenarios(self) -> list[tuple[dict[str, Any], Scenario]]:
        """Every cell as ``(description, scenario)``; the description keys the heat maps."""
        out: list[tuple[dict[str, Any], Scenario]] = []
        for a, b in self.step_cells():
            kind = "step" if b > a else "release"
            name = f"{kind}_{a:g}_to_{b:g}"
            sc = Scenario(
                name=name, description=f"{a:g} -> {b:g} bar from a held level",
                duration=self.hold + self.after, sample_time=self.sample_time, kind="step",
                reference={"initial": a, "final": b, "t_step": self.hold},
                noise_rms=self.noise_rms, eval_start=self.hold,
            )
            out.append(({"cell": name, "type": kind, "from": a, "to": b}, sc))
        span = self.ramp_high - self.ramp_low
        for rate in self.ramp_rates:
            t_ramp = span / rate
            for kind, lo, hi in (("ramp_apply", self.ramp_low, self.ramp_high),
                                 ("ramp_release", self.ramp_high, self.ramp_low)):
                start = 0.05 if lo == self.ramp_low else self.hold
                name = f"{kind}_{rate:g}"
                sc = Scenario(
                    name=name, description=f"{lo:g} -> {hi:g} bar at {rate:g} bar/s",
                    duration=start + t_ramp + 0.3, sample_time=self.sample_time, kind="ramp",
                    reference={"initial": lo, "final": hi, "rate": rate, "t_start": start},
                    noise_rms=self.noise_rms, eval_start=start,
                )
                out.append(({"cell": name, "type": kind, "rate": rate, "from": lo, "to": hi},
                            sc))
        return out


#: The envelope grid (the demo runs it): 29 step/release cells, 8 ramp cells and the two held
#: steps to 200 bar.
FULL_GRID = EnvelopeGrid()
#: A coarser grid for quick runs: 12 step/release cells, 4 ramp cells and the held steps.
COARSE_GRID = EnvelopeGrid(step_from=(0.0, 50.0, 150.0), step_to=(10.0, 60.0, 100.0, 180.0),
                           ramp_rates=(300.0, 3000.0))
#: A denser grid, for a model about to be trusted: steps from every held level 0, 20, ..., 180
#: bar to every level 10, 30, ..., 190 bar (100 step/release cells), the 8 ramp cells and the
#: held steps.
DENSE_GRID = EnvelopeGrid(step_from=tuple(float(a) for a in range(0, 181, 20)),
                          step_to=tuple(float(b) for b in range(10, 191, 20)))
GRIDS: dict[str, EnvelopeGrid] = {"full": FULL_GRID, "coarse": COARSE_GRID, "dense": DENSE_GRID,
                                  "none": EnvelopeGrid(step_from=(), step_to=(), ramp_rates=(),
                                                       held_from=())}


def _num(value: Any) -> float | None:
    return None if value is None or not math.isfinite(float(value)) else float(value)


def compare_cell(ref: ClosedLoopResult, sur: ClosedLoopResult, scenario: Scenario
                 ) -> dict[str, Any]:
    """Scores of one grid cell: reference and surrogate metrics and their differences.

    Returns
    -------
    dict
        ``reference`` / ``surrogate`` (t90 and rise time in s, overshoot in %, lowest pressure
        of the whole run ``min_pressure`` and from the step or ramp on ``min_pressure_after``,
        in bar), ``t90_error_pct`` (100 (t90_s − t90_r) / t90_r),
        ``overshoot_error_pp``, ``rms_difference`` (bar, RMS of the pressure difference from
        the step or ramp on), ``within`` (step cells: t90 and overshoot inside the targets;
        ``None`` for ramps), ``completed`` and ``surrogate_extrapolated`` (the surrogate FMU
        set its ``extrapolating`` output during the run).
    """
    e_ref, e_sur = evaluate(ref, scenario), evaluate(sur, scenario)
    keys = ("t90", "rise_time", "overshoot", "settling_time", "rms_error")
    cell: dict[str, Any] = {
        "reference": {k: e_ref["metrics"].get(k) for k in keys if k in e_ref["metrics"]},
        "surrogate": {k: e_sur["metrics"].get(k) for k in keys if k in e_sur["metrics"]},
        "completed": bool(ref.ok and sur.ok),
        "surrogate_extrapolated": bool(sur.info.get("extrapolated", False)),
    }
    for key, res in (("reference", ref), ("surrogate", sur)):
        after = res.pressure[res.time >= scenario.eval_start - 1e-12]
        cell[key]["min_pressure"] = _num(np.min(res.pressure)) if res.n_samples else None
        cell[key]["min_pressure_after"] = _num(np.min(after)) if after.size else None
    n = min(ref.n_samples, sur.n_samples)
    sel = ref.time[:n] >= scenario.eval_start - 1e-12
    diff = sur.pressure[:n][sel] - ref.pressure[:n][sel]
    cell["rms_difference"] = _num(np.sqrt(np.mean(diff**2))) if diff.size else None
    t_r, t_s = cell["reference"].get("t90"), cell["surrogate"].get("t90")
    o_r, o_s = cell["reference"].get("overshoot"), cell["surrogate"].get("overshoot")
    cell["t90_error_pct"] = (100.0 * (t_s - t_r) / t_r
                             if t_r is not None and t_s is not None and t_r > 0 else None)
    cell["overshoot_error_pp"] = o_s - o_r if o_r is not None and o_s is not None else None
    if scenario.kind == "step":
        cell["within"] = bool(cell["completed"] and not cell_misses(cell))
    else:
        cell["within"] = None
    return cell


def cell_misses(cell: dict[str, Any]) -> list[str]:
    """The per-cell bounds of :data:`ENVELOPE_TARGETS` a step cell misses: ``"t90"``,
    ``"overshoot"``; empty when both hold.

    A metric that only one of the two plants has misses its bound; one that neither has (a
    controller too slow to reach 90 % in the scoring window on either plant) agrees, the rule
    of the scenarios' fidelity checks.
    """
    misses = []
    for name, key, bound in (("t90", "t90_error_pct", 100.0 * ENVELOPE_TARGETS["t90_rel"]),
                             ("overshoot", "overshoot_error_pp",
                              ENVELOPE_TARGETS["overshoot_pp"])):
        err = cell.get(key)
        if err is None:
            neither = (cell.get("reference", {}).get(name) is None
                       and cell.get("surrogate", {}).get(name) is None)
            if not neither:
                misses.append(name)
        elif abs(err) > bound + 1e-9:
            misses.append(name)
    return misses
