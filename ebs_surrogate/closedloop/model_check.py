"""Closed-loop check of a trained plant model: does it stay physical under a boost controller?

The fit on recorded data scores the model in open loop, on the commands the recording holds.
In a closed loop the controller answers the model's own outputs, and a model that is wrong in a
combination of regressors no recording visits (a large servo error at a mid volume, say) can
run away there although every validation fit looks good.  :func:`closed_loop_check` runs the
shipped scenarios and the dense envelope grid (:data:`~.envelope.DENSE_GRID`) with the nominal
controller around the model itself (in process, :class:`~.plants.NarxPlant`, the same guarded
free run as the FMU) and reports what a physical brake circuit never does:

* its pressure falls below :data:`PRESSURE_FLOOR` (−1 bar: below that the fluid would be in
  tension; the reference physics stays above −0.5 bar);
* an output reaches the free-run guard's bound (the training range widened by the guard margin):
  the model ran away and the guard holds it there;
* on a step up to a pressure its training records reach, its pressure never gets to 90 % of the
  step: the model *stalls* at a spurious equilibrium (a combination of regressors no record
  visits, inside every term's own range, where the guard does not act), and would fail a
  controller that the plant passes;
* on such a step, before it gets to 90 %, its pressure falls by more than :data:`DIP_FRACTION`
  of the step (and more than :data:`DIP_MIN_BAR`) below the highest pressure it had reached:
  the model *dips* during an apply.  The plant's pressure rises while the demand only does
  (the reference physics falls by at most 0.01 bar on the dense grid's steps); a model that
  leaves its data on the way can lose half the step there, as one of the reference data's
  models did (52 bar on the step from 100 to 190 bar);
* on a step to :data:`HOLD_FRACTION` of the highest pressure of its training data, held for
  :data:`HOLD_SECONDS`, its pressure falls (by the dip bounds) after it got there: the model
  does not *hold* a demand the controller holds.  A brake circuit's pressure is a function of
  the fluid in it; a model whose pressure at a held volume decays near the top of its data
  makes the controller push the volume past the data, where the pressure can fall to the floor
  (two of the six actuator models of an earlier recipe of the reference data did so on a held
  190 bar demand, 3 s long; the grid's runs, 0.5 s after each step, saw none of it).

It needs no reference plant, so it also applies to a model of a real actuator; it checks that
the model is physically plausible in closed loop, not that it agrees with the plant (that is
``ebs-surrogate fidelity``).  ``train`` runs it for every model with the plant interface and
stores the result in the model's metrics; each finding is a plain-language verdict.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import FmuError
from ..signals import unit_of
from ..units import SAMPLE_TIME
from .controllers import make_controller
from .envelope import DENSE_GRID, ENVELOPE_TARGETS, EnvelopeGrid, held_step
from .harness import run_closed_loop
from .metrics import step_metrics
from .plants import INPUT, OUTPUTS, NarxPlant
from .scenario_model import Scenario
from .scenarios import known_scenarios, load_scenario

__all__ = ["DIP_FRACTION", "DIP_MIN_BAR", "HOLD_FRACTION", "HOLD_SECONDS", "PRESSURE_FLOOR",
           "closed_loop_check", "hold_scenarios", "record_closed_loop_check"]

#: Lowest pressure a physical brake circuit can show, bar (the fidelity target's floor).
PRESSURE_FLOOR = ENVELOPE_TARGETS["min_pressure_bar"]
#: A fall during a step up larger than this fraction of the step (and :data:`DIP_MIN_BAR`) is a dip.
DIP_FRACTION = 0.1
#: Smallest fall during a step up that counts as a dip, bar (sensor-noise size falls do not).
DIP_MIN_BAR = 1.0
#: Level of the held steps, as a fraction of the highest pressure of the training data.
HOLD_FRACTION = 0.97
#: How long the held steps hold their level, s.
HOLD_SECONDS = 3.0
#: How long a held step holds its start level first, s.
_HOLD_LEAD = 0.3


def hold_scenarios(p_data: float, *, noise_rms: float = 0.0) -> list[Scenario]:
    """Steps from rest and from half-way to ``HOLD_FRACTION * p_data`` bar, held.

    Parameters
    ----------
    p_data : float
        Highest pressure of the model's training data, bar.
    noise_rms : float
        Measurement noise of the runs, bar rms.

    Returns
    -------
    list of Scenario
        Two steps (none when ``p_data`` is not a finite pressure above 10 bar), each holding
        its start level :data:`_HOLD_LEAD` s and its level :data:`HOLD_SECONDS` s.
    """
    if not (math.isfinite(p_data) and p_data > 10.0):
        return []
    level = round(HOLD_FRACTION * p_data, 1)
    return [held_step(a, level, lead=_HOLD_LEAD, held_for=HOLD_SECONDS, noise_rms=noise_rms)
            for a in (0.0, round(level / 2.0, 1))]


def closed_loop_check(
    model: Any, *, controller: str = "nominal", grid: EnvelopeGrid = DENSE_GRID, seed: int = 0,
) -> dict[str, Any]:
    """Run the model as the plant of a closed loop and report where it stops being physical.

    Parameters
    ----------
    model : NarxModel
        A model with the plant interface (input ``plunger_cmd``, outputs ``actuator_pressure``
        and ``actuator_volume``) sampled at the scenarios' 1 ms.
    controller : str
        Controller name (:func:`~.controllers.make_controller`).
    grid : EnvelopeGrid
        Envelope cells run after the shipped scenarios.
    seed : int
        Measurement-noise seed.

    Returns
    -------
    dict
        ``{"skipped": reason}`` for a model without the plant interface or sample time; else
        ``controller``, ``runs`` (count), ``lowest_pressure`` and ``lowest_run``,
        ``below_floor`` (runs whose pressure fell below :data:`PRESSURE_FLOOR`), ``at_bound``
        (runs where an output reached its guard bound), ``stalled`` (steps up to a pressure
        of the training data whose pressure never got to 90 % of the step), ``dipped`` (such
        steps where it fell by more than :data:`DIP_FRACTION` of the step on the way, worst
        first), ``sagged`` (held steps, :func:`hold_scenarios`, whose pressure fell below the
        demand by more than the dip bounds after reaching it, worst first), ``limited_runs``
        (runs where an output limit of the model held an output,
        :mod:`ebs_surrogate.identification.limits`),
        ``guarded_runs`` (runs where the guard acted at all) and ``verdicts`` (plain lines,
        empty when the model stayed physical).
    """
    try:
        plant = NarxPlant(model)
    except FmuError as exc:
        return {"skipped": str(exc)}
    if not math.isclose(plant.sample_time, SAMPLE_TIME, rel_tol=1e-9):
        return {"skipped": f"the model samples at {plant.sample_time:g} s, the scenarios at "
                           f"{SAMPLE_TIME:g} s"}
    for name in (INPUT, *OUTPUTS):
        unit = model.units.get(name, "")
        if unit.strip() and unit.strip() != unit_of(name):
            return {"skipped": f"`{name}` is in {unit}, the closed loop runs in {unit_of(name)}"}
    st = model.structure
    idx = [st.outputs.index(name) for name in OUTPUTS]
    ylo, yhi = (b[idx] for b in model.guard_bounds()[2:])
    limits = None if model.output_limits is None else [b[idx] for b in model.output_limits]
    p_data = float(model.output_upper[idx[0]]) if model.output_upper is not None else math.inf
    holds = hold_scenarios(p_data, noise_rms=grid.noise_rms)
    cases = [load_scenario(name) for name in known_scenarios()]
    cases += [sc for _, sc in grid.scenarios()] + holds
    lowest, lowest_run = math.inf, ""
    below: list[str] = []
    at_bound: list[str] = []
    limited: list[str] = []
    stalled: list[str] = []
    dipped: list[tuple[float, str]] = []
    sagged: list[tuple[float, str]] = []
    steps_up = 0
    guarded = 0
    for sc in cases:
        run = run_closed_loop(make_controller(controller, sample_time=SAMPLE_TIME), plant, sc,
                              seed=seed, plant_name=model.name)
        y = np.column_stack([run.outputs[name] for name in OUTPUTS])
        p_min = float(np.min(y[:, 0]))
        if p_min < lowest:
            lowest, lowest_run = p_min, sc.name
        if p_min < PRESSURE_FLOOR:
            below.append(sc.name)
        if np.any((y <= ylo) | (y >= yhi)):
            at_bound.append(sc.name)
        if limits is not None and np.any((y == limits[0]) | (y == limits[1])):
            limited.append(sc.name)
        guarded += plant.guard_count > 0
        stall = _stall(sc, run, p_data)
        if stall is not None:
            steps_up += 1
            if stall:
                stalled.append(stall)
            fall = _dip(sc, run)
            if fall is not None:
                dipped.append(fall)
        if sc in holds:
            sag = _sag(sc, run)
            if sag is not None:
                sagged.append(sag)
    dipped.sort(key=lambda item: -item[0])
    sagged.sort(key=lambda item: -item[0])
    n = len(cases)
    verdicts = []
    where = f"in closed loop with the {controller} boost controller"
    if at_bound:
        verdicts.append(
            f"{where} the model RUNS AWAY: an output reached its guard bound in "
            f"{len(at_bound)} of {n} runs (first: {at_bound[0]}); do not use it as a plant"
        )
    if below:
        verdicts.append(
            f"{where} the model's pressure fell below {PRESSURE_FLOOR:g} bar in {len(below)} of "
            f"{n} runs (lowest {lowest:.2f} bar, {lowest_run}); a brake circuit stays above it"
        )
    if stalled:
        verdicts.append(
            f"{where} the model STALLS: its pressure never reached 90 % of the step in "
            f"{len(stalled)} of {steps_up} steps up to pressures its training data reach "
            f"(first: {stalled[0]}); a plant that stalls fails a controller the real one passes"
        )
    if dipped:
        verdicts.append(
            f"{where} the model's pressure FALLS DURING AN APPLY: on {len(dipped)} of {steps_up} "
            f"steps up it fell by more than {100 * DIP_FRACTION:g} % of the step before "
            f"reaching 90 % of it (worst: {dipped[0][1]}); a brake circuit's pressure does not "
            "fall while the demand only rises"
        )
    if sagged:
        verdicts.append(
            f"{where} the model does NOT HOLD a held demand: on {len(sagged)} of {len(holds)} "
            f"steps to {100 * HOLD_FRACTION:g} % of the highest pressure of its training data, "
            f"held {HOLD_SECONDS:g} s, its pressure fell below the demand after reaching it "
            f"(worst: {sagged[0][1]}); a brake circuit holds the pressure its controller holds"
        )
    return {"controller": controller, "runs": n, "lowest_pressure": lowest,
            "lowest_run": lowest_run, "below_floor": below, "at_bound": at_bound,
            "stalled": stalled, "dipped": [text for _, text in dipped],
            "sagged": [text for _, text in sagged],
            "limited_runs": limited, "guarded_runs": int(guarded), "verdicts": verdicts}


def _stall(sc: Any, run: Any, p_data: float) -> str | None:
    """For a step up to at most ``p_data`` bar: ``""`` if the pressure got to 90 % of it, else
    a description of where it stopped; ``None`` for any other run."""
    if sc.kind != "step" or not run.ok:
        return None
    a, b, t_step = (float(sc.reference[k]) for k in ("initial", "final", "t_step"))
    if not a < b <= p_data:
        return None
    if math.isfinite(step_metrics(run.time, run.pressure, t_step=t_step, initial=a,
                                  final=b)["t90"]):
        return ""
    top = float(np.max(run.pressure[run.time >= t_step - 1e-12]))
    return f"{sc.name}: {a:g} -> {b:g} bar, at most {top:.1f} bar"


def _dip(sc: Any, run: Any) -> tuple[float, str] | None:
    """For a step up (one :func:`_stall` scores): the largest fall of the pressure below the
    highest it had reached, from the step until it first gets to 90 % of the step (the whole
    rest of the run if it never does), with a description, when that exceeds the dip bounds;
    else None."""
    a, b, t_step = (float(sc.reference[k]) for k in ("initial", "final", "t_step"))
    p = run.pressure[run.time >= t_step - 1e-12]
    reached = np.flatnonzero(p >= a + 0.9 * (b - a))
    seg = p[: int(reached[0]) + 1] if reached.size else p
    if not seg.size:
        return None
    fall = float(np.max(np.maximum.accumulate(seg) - seg))
    if fall > max(DIP_FRACTION * (b - a), DIP_MIN_BAR):
        return fall, f"{sc.name}: {a:g} -> {b:g} bar, fell by {fall:.1f} bar"
    return None


def _sag(sc: Any, run: Any) -> tuple[float, str] | None:
    """For a held step (:func:`hold_scenarios`): how far the pressure fell below the demand
    after it first got to 90 % of the step, with a description, when that exceeds the dip
    bounds; else None (also when it never got there: :func:`_stall` reports that)."""
    if not run.ok:
        return None
    a, b, t_step = (float(sc.reference[k]) for k in ("initial", "final", "t_step"))
    p = run.pressure[run.time >= t_step - 1e-12]
    reached = np.flatnonzero(p >= a + 0.9 * (b - a))
    if not reached.size:
        return None
    seg = p[int(reached[0]):]
    low = float(np.min(seg))
    if b - low > max(DIP_FRACTION * (b - a), DIP_MIN_BAR):
        at = float(run.time[run.time >= t_step - 1e-12][int(reached[0]) + int(np.argmin(seg))])
        return b - low, (f"{sc.name}: {a:g} -> {b:g} bar, fell to {low:.1f} bar "
                         f"{at - t_step:.2f} s after the step")
    return None


def record_closed_loop_check(model: Any) -> dict[str, Any]:
    """:func:`closed_loop_check` with the defaults, stored in the model's metrics.

    Unless the check was skipped, the result goes to ``model.metrics["closed_loop_check"]``
    and its verdicts are appended to ``model.metrics["verdicts"]`` and
    ``model.metrics["model_verdicts"]`` (what ``train`` and the demo write to the model file;
    ``evaluate`` repeats the latter on every record).  Returns the result.
    """
    check = closed_loop_check(model)
    if "skipped" not in check:
        model.metrics["closed_loop_check"] = check
        for key in ("verdicts", "model_verdicts"):
            model.metrics[key] = [*model.metrics.get(key, []), *check["verdicts"]]
    return check
