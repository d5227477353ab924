"""The closed-loop job behind ``ebs-surrogate closed-loop``: run, score, compare, write files.

:func:`run_closed_loop_job` runs one scenario with one controller against one plant and writes
``result.csv``, ``metrics.json`` and ``response.png``; it returns a :class:`ClosedLoopRun` (the
CLI prints it and picks the exit code).  :func:`run_scenario` is the step shared with the suite
runner (:mod:`.suite`).  Scoring (:func:`evaluate`) and the surrogate-vs-reference
checks (:data:`FIDELITY_TARGETS`, :func:`fidelity_checks`) are shared with :mod:`.fidelity`.

Controllers come from :func:`~.controller_io.open_controller`, plants from
:func:`~.plant_io.open_plant`, baselines from :mod:`.baselines`.  The loop runs at the
controller's sample time: a scenario written for another sample time is run at the controller's
(its reference is a function of time; ``delay_samples`` counts controller samples).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import json
import math
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError, ScenarioError
from ..fileio import (
    atomic_write_text,
    check_writable_dir,
    ensure_writable_dir,
    removing_new_folders,
)
from ..plant.generate import check_seed
from .baselines import (
    DEFAULT_TOLERANCES,
    BaselineSpec,
    check_update,
    compare_baseline,
    load_baseline,
    resolve_baseline,
    write_baseline,
)
from .controller_io import ControllerSource, open_controller
from .harness import ClosedLoopResult, run_closed_loop
from .loop_result import assemble_result
from .metrics import step_metrics, tracking_metrics
from .plant_io import PlantSource, build_physics_fmu, open_plant
from .runresult import ClosedLoopRun, baseline_failures, failure_lines, limit_failures
from .scenario_model import Scenario, check_sample_time, whole_samples
from .scenarios import load_scenario
from .surrogate_file import beyond_data
from .watchdog import Stuck, TimeLimit, opening, time_limit

__all__ = [
    "ClosedLoopRun", "run_closed_loop_job", "run_scenario", "skipped_run", "at_sample_time",
    "check_seed", "write_run", "failure_lines", "limit_failures", "baseline_failures",
    "evaluate", "compare_baseline", "write_result_csv", "build_physics_fmu",
    "DEFAULT_TOLERANCES", "FIDELITY_TARGETS", "fidelity_checks", "update_baseline_file",
]

#: Surrogate-vs-physics targets: ``(kind, bound)`` with kind ``rel`` (fraction), ``pp`` (points
#: of a percentage) or ``rel_or_abs`` (fraction, or the absolute bound in bar if that is larger).
FIDELITY_TARGETS: dict[str, tuple[str, float] | tuple[str, float, float]] = {
    "rise_time": ("rel", 0.10),
    "t90": ("rel", 0.10),
    "overshoot": ("pp", 2.0),
    "rms_error": ("rel_or_abs", 0.20, 0.5),
}

_CSV_COLUMNS = ("time", "reference", "plunger_cmd", "actuator_pressure", "actuator_volume")


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def evaluate(result: ClosedLoopResult, scenario: Scenario) -> dict[str, Any]:
    """Metrics of a run and the verdict of every scenario limit.

    Returns
    -------
    dict
        ``metrics`` (name → value, ``None`` for nan/inf), ``limits`` (name → ``{"min", "max",
        "value", "pass"}``), ``passed`` (every limit passed and the run completed).
    """
    metrics: dict[str, float] = {}
    t = result.time
    if np.count_nonzero(t >= scenario.eval_start - 1e-12) >= 2:
        metrics.update(
            tracking_metrics(
                t, result.reference, result.pressure, result.command, t_start=scenario.eval_start
            )
        )
        step = scenario.step
        if step is not None and np.count_nonzero(t >= step[0] - 1e-12) >= 3:
            t_step, initial, final = step
            metrics.update(
                step_metrics(result.time, result.pressure, t_step=t_step, initial=initial,
                             final=final)
            )
    limits: dict[str, Any] = {}
    for limit in scenario.limits:
        value = metrics.get(limit.metric, math.nan)
        limits[limit.metric] = {
            "min": limit.min,
            "max": limit.max,
            "value": _finite_or_none(value),
            "pass": bool(result.ok and limit.check(value)),
        }
    passed = result.ok and all(v["pass"] for v in limits.values())
    return {
        "metrics": {k: _finite_or_none(v) for k, v in metrics.items()},
        "limits": limits,
        "passed": bool(passed),
    }


def write_result_csv(result: ClosedLoopResult, path: str | Path) -> None:
    """Write ``time, reference, plunger_cmd, actuator_pressure, actuator_volume`` atomically."""
    data = np.column_stack(
        [result.time, result.reference, result.command, result.outputs["actuator_pressure"],
         result.outputs["actuator_volume"]]
    )
    buf = io.StringIO()
    buf.write(",".join(_CSV_COLUMNS) + "\n")
    np.savetxt(buf, data, delimiter=",", fmt="%.9g")
    atomic_write_text(path, buf.getvalue())


def at_sample_time(scenario: Scenario, dt: float) -> Scenario:
    """``scenario`` run at the controller's sample time ``dt`` (s): itself if that is its own.

    Raises
    ------
    ScenarioError
        If ``dt`` is below :data:`~.scenario_model.MIN_SAMPLE_TIME`, longer than the scenario,
        its ``duration`` is not a whole number of ``dt`` or fewer than 2 samples of ``dt`` lie
        at or after ``options.eval_start`` (naming the scenario and the controller's sample
        time).  Callers then check the length and the samples to score
        at ``dt`` (:meth:`~.scenario_model.Scenario.check_length`).
    """
    if math.isclose(scenario.sample_time, dt, rel_tol=1e-9, abs_tol=0.0):
        return scenario
    where = str(scenario.source) if scenario.source is not None else f"scenario `{scenario.name}`"
    check_sample_time(dt, f"{where}: the controller's sample time")
    if dt > scenario.duration:
        raise ScenarioError(f"{where}: the controller's sample time {dt:g} s is longer than "
                            f"`duration` ({scenario.duration:g} s)")
    if not whole_samples(scenario.duration, dt):
        raise ScenarioError(f"{where}: `duration` ({scenario.duration:g} s) is not a whole "
                            f"number of the controller's sample times ({dt:g} s): "
                            f"{scenario.duration / dt:.6g} samples")
    run = dataclasses.replace(scenario, sample_time=float(dt))
    scored = run.scored_samples()
    if scored < 2:  # what check_length refuses, in words that name the controller
        raise ScenarioError(f"{where}: `options.eval_start` ({scenario.eval_start:g} s) leaves "
                            f"{scored} sample(s) to score at the controller's sample time "
                            f"({dt:g} s); the metrics need at least 2")
    return run


def run_scenario(
    scenario: Scenario,
    controller: ControllerSource,
    plant: PlantSource,
    *,
    seed: int = 0,
    baseline: Mapping[str, Any] | None = None,
    baseline_file: str | None = None,
) -> ClosedLoopRun:
    """Run one scenario (at the controller's sample time) and score it; writes nothing.

    Parameters
    ----------
    scenario : Scenario
        What to run.
    controller : ControllerSource
        From :func:`~ebs_surrogate.closedloop.controller_io.open_controller`; reset before the run.
    plant : PlantSource
        From :func:`~ebs_surrogate.closedloop.plant_io.open_plant`; re-initialised before the run.
    seed : int
        Measurement-noise seed.
    baseline : mapping, optional
        Baseline document to compare the metrics with.
    baseline_file : str, optional
        Its file, recorded in the document.

    Raises
    ------
    EbsError
        If the plant's step size does not fit the controller's sample time, or the run would
        have too many samples at the controller's (:meth:`~.scenario_model.Scenario.check_length`).
    """
    ctrl = controller.controller(scenario.sample_time)
    sc = at_sample_time(scenario, ctrl.sample_time)
    sc.check_length()
    fmu = plant.plant(ctrl.sample_time)
    result = run_closed_loop(ctrl, fmu, sc, seed=seed, plant_name=plant.label)
    if sc is not scenario:  # run at the controller's sample time, not the file's
        result.info["scenario_sample_time"] = scenario.sample_time
    if fmu.extrapolated:
        result.info["extrapolated"] = True
    if beyond_data(sc, plant.data_top):
        result.info["demand_beyond_data"] = plant.data_top
    report = evaluate(result, sc)
    doc: dict[str, Any] = {
        "scenario": sc.name,
        "description": sc.description,
        "plant": plant.spec,
        "controller": controller.spec,
        "sample_time": sc.sample_time,
        "seed": seed,
        "completed": result.ok,
        "message": result.message,
        **report,
        "baseline": None,
    }
    if result.info:
        doc["info"] = result.info
    passed = report["passed"]
    if baseline is not None:
        cmp = compare_baseline(report["metrics"], dict(baseline))
        doc["baseline"] = {"file": baseline_file, **cmp}
        passed = passed and cmp["passed"]
    doc["passed"] = bool(passed)
    return ClosedLoopRun(doc, result)


def skipped_run(scenario: Scenario, controller: ControllerSource, plant: PlantSource, *,
                seed: int, reason: str, baseline_file: str | None = None,
                samples: Any = None) -> ClosedLoopRun:
    """The document of a scenario that was not run, or not to its end (``completed`` false,
    every limit failed).

    Parameters
    ----------
    scenario : Scenario
        The scenario.
    controller, plant : ControllerSource, PlantSource
        Named in the document.
    seed : int
        Measurement-noise seed.
    reason : str
        Why it was not run; the document's ``message``.
    baseline_file : str, optional
        The baseline it would have been compared with (recorded, not compared).
    samples : tuple, optional
        What a run that stopped answering had recorded (:attr:`~.watchdog.Stuck.samples`):
        kept in the result (``result.csv``, the figure), the last sample marked as the failure.
    """
    if samples is None:
        result = ClosedLoopResult.not_run(reason, scenario=scenario.name, plant=plant.label,
                                          controller=controller.spec)
    else:
        time_, ref, recorded = samples
        result = assemble_result(time_, ref, recorded, (len(recorded[1]) - 1, 3, reason),
                                 scenario=scenario.name, plant=plant.label,
                                 controller=controller.spec)
    report = evaluate(result, scenario)
    doc: dict[str, Any] = {
        "scenario": scenario.name, "description": scenario.description, "plant": plant.spec,
        "controller": controller.spec, "sample_time": scenario.sample_time, "seed": seed,
        "completed": False, "message": reason, **report,
        "baseline": None if baseline_file is None else {"file": baseline_file,
                                                        "compared": False},
        "passed": False,
    }
    return ClosedLoopRun(doc, result)


def write_run(run: ClosedLoopRun, out_dir: str | Path, *, plot: bool = True) -> None:
    """Write ``result.csv``, ``metrics.json`` and (``plot``) ``response.png`` into ``out_dir``.

    Without ``plot``, a ``response.png`` of an earlier run is removed (it would not match).
    The three are a set: if writing one fails (a full disk), none of them is left.  A figure
    that cannot be drawn (matplotlib raises) does not throw the results away: ``result.csv``
    and ``metrics.json`` stay, no ``response.png`` is left and :attr:`ClosedLoopRun.plot_error`
    says why in one line.
    """
    out = Path(out_dir)
    try:
        write_result_csv(run.result, out / "result.csv")
        atomic_write_text(out / "metrics.json", json.dumps(run.document, indent=2) + "\n")
        if not plot or not run.result.n_samples:
            (out / "response.png").unlink(missing_ok=True)
        else:
            run.plot_error = _write_response_png(run, out / "response.png")
    except BaseException:
        for name in RUN_FILES:
            with contextlib.suppress(OSError):
                (out / name).unlink(missing_ok=True)
        raise
    run.out_dir = out


def _write_response_png(run: ClosedLoopRun, path: Path) -> str | None:
    """Draw and write ``response.png``; None, or why the figure could not be drawn."""
    from ..reporting.plots import new_figure, plot_closed_loop, write_figure

    def draw() -> Any:
        fig, axes = new_figure(2)
        plot_closed_loop(run.result, axes)
        return fig

    return write_figure(draw, path)


#: The files :func:`write_run` writes.
RUN_FILES = ("result.csv", "metrics.json", "response.png")


def _first_sample_time(controller: ControllerSource, scenario: Scenario) -> float:
    """The controller's sample time for ``scenario``, checked with it (as the run will be)."""
    dt = controller.controller(scenario.sample_time).sample_time
    at_sample_time(scenario, dt).check_length()
    return dt


def run_closed_loop_job(
    plant: str,
    scenario: str,
    out_dir: str | Path,
    *,
    controller: str = "nominal",
    controller_map: str | Mapping[str, str] | None = None,
    plant_map: str | Mapping[str, str] | None = None,
    baseline: BaselineSpec | None = None,
    update_baseline: bool = False,
    seed: int = 0,
    timeout: TimeLimit | None = None,
    done: Callable[[ClosedLoopRun], int] | None = None,
) -> ClosedLoopRun:
    """Run one scenario against one plant; write ``result.csv``, ``metrics.json``, ``response.png``.

    Parameters
    ----------
    plant : str
        ``physics``, a plant FMU or a plant file (:func:`~.plant_io.open_plant`).
    scenario : str
        Shipped scenario name or path of a scenario TOML file.
    out_dir : path-like
        Output directory (created if needed).
    controller : str
        ``nominal``, ``detuned``, a controller FMU, a controller file or ``module:function``
        (:func:`~ebs_surrogate.closedloop.controller_io.open_controller`).
    controller_map, plant_map : str or mapping, optional
        Variable names of a controller / plant FMU (``role=variable,...``).
    baseline : True, path-like, optional
        ``True`` for the shipped baselines, a directory (``DIR/<scenario>.json``, else the
        shipped one) or a file to compare the metrics with.
    update_baseline : bool
        Write the metrics of this run as the new baseline (keeping the file's tolerances) instead
        of comparing.  Needs ``baseline`` (an existing directory, or a file in one; not the
        shipped baselines, however the path is spelt).  A run that did not complete writes no
        baseline (``baseline.updated`` is false and the run fails).
    seed : int
        Seed of the measurement noise (a whole number >= 0).
    timeout : TimeLimit, optional
        Wall-clock limit of the run (none by default).  A run that exceeds it fails
        (``timed out: ...``, naming the FMU and its call), its files are written and the
        process ends (:func:`~.watchdog.time_limit`) with the code ``done`` returns, else 1;
        with exit code 2 if the FMU was stuck in its first initialisation.
    done : callable, optional
        Called with the :class:`ClosedLoopRun` of a run that ran out of time, from the
        watchdog thread, before the process ends; returns the exit code.

    Returns
    -------
    ClosedLoopRun
        ``passed`` / ``exit_code``: every limit (and the baseline comparison) passed.

    Raises
    ------
    EbsError
        Bad input (``ScenarioError``, ``FmuError``, ``DataError``) with a one-line message,
        raised before any file or directory is written.
    """
    if update_baseline and baseline is None:
        raise DataError("update_baseline needs a baseline directory or file",
                        argument="update_baseline")
    seed = check_seed(seed)
    sc = load_scenario(scenario)
    base_doc: dict[str, Any] | None = None
    base_path = (resolve_baseline(baseline, sc.name, for_writing=update_baseline)
                 if baseline is not None else None)
    if base_path is not None and not update_baseline:
        base_doc = load_baseline(base_path, sc.name)
    elif base_path is not None:
        check_update(base_path, sc.name)
    check_writable_dir(out_dir, argument="out_dir")
    base_file = None if base_path is None else str(base_path)

    def expired(t0: float, stuck: Stuck) -> int:
        """The run ran out of time: it fails and its files are written."""
        assert timeout is not None
        stuck.refuse_first(timeout, sc.duration)
        message = stuck.message(timeout, sc.duration)
        run = skipped_run(sc, ctrl, source, seed=seed, reason=f"timed out: {message}",
                          baseline_file=base_file, samples=stuck.samples)
        run.wall_time = time.perf_counter() - t0
        _write_job(run, sc, out_dir, base_path if update_baseline else None,
                   controller=controller, plant=plant, seed=seed)
        return done(run) if done is not None else run.exit_code

    with contextlib.ExitStack() as stack:
        with opening(timeout):
            # the plant first: see the notes of open_plant
            source = stack.enter_context(open_plant(plant, plant_map=plant_map,
                                                    check_sample_time=None))
            ctrl = stack.enter_context(open_controller(controller, controller_map=controller_map))
            source.plant(_first_sample_time(ctrl, sc))
        t0 = time.perf_counter()
        limit = None if timeout is None else timeout.seconds(sc.duration)
        with time_limit(limit, functools.partial(expired, t0)):
            run = run_scenario(sc, ctrl, source, seed=seed, baseline=base_doc,
                               baseline_file=base_file)
        run.wall_time = time.perf_counter() - t0
    _write_job(run, sc, out_dir, base_path if update_baseline else None,
               controller=controller, plant=plant, seed=seed)
    return run


def _write_job(run: ClosedLoopRun, sc: Scenario, out_dir: str | Path, base_path: Path | None,
               *, controller: str, plant: str, seed: int) -> None:
    """Write the files of a ``closed-loop`` run, and its metrics as the baseline
    ``base_path`` (``--update-baseline``) if given."""
    # created only now: a run refused on its input (exit 2) leaves no empty directory, nor
    # does one whose files cannot be written
    with removing_new_folders(out_dir):
        out = ensure_writable_dir(out_dir, argument="out_dir")
        if base_path is not None:
            update_baseline_file(run, sc, base_path, controller=controller, plant=plant,
                                 seed=seed)
        write_run(run, out)


def update_baseline_file(run: ClosedLoopRun, sc: Scenario, base_path: Path, *,
                         controller: str, plant: str, seed: int) -> None:
    """Write ``run``'s metrics as the baseline ``base_path`` of ``sc`` (``--update-baseline``).

    A run that did not complete has no metrics worth keeping: the file is left as it is and
    the run fails (``baseline.updated`` is false, with a message).  Tolerances of the file
    replaced are kept (:func:`~.baselines.write_baseline`).
    """
    if run.document["completed"] and run.document["metrics"]:
        write_baseline(base_path, scenario=sc.name, controller=str(controller),
                       plant=str(plant), seed=seed, metrics=run.document["metrics"])
        run.document["baseline"] = {"file": str(base_path), "updated": True}
    else:
        run.document["baseline"] = {"file": str(base_path), "updated": False,
                                    "message": "not updated: the run did not complete"}
        run.document["passed"] = False


def fidelity_checks(phys: dict[str, Any], surr: dict[str, Any]) -> dict[str, Any]:
    """The :data:`FIDELITY_TARGETS` checks of a surrogate's metrics against the physics'.

    Parameters
    ----------
    phys, surr : dict
        The ``metrics`` of :func:`evaluate` for the physics (reference) and the surrogate run.

    Returns
    -------
    dict
        For each target metric either run has: ``physics``, ``surrogate``, ``difference``
        (surrogate minus physics), ``bound`` and ``pass`` (the difference within the bound;
        where either value is None, difference and bound are None and ``pass`` is whether
        both are).
    """
    checks: dict[str, Any] = {}
    for name, target in FIDELITY_TARGETS.items():
        a, b = phys.get(name), surr.get(name)
        if name not in phys and name not in surr:
            continue
        if a is None or b is None:
            checks[name] = {"physics": a, "surrogate": b, "difference": None,
                            "bound": None, "pass": a is None and b is None}
            continue
        diff = float(b) - float(a)
        if target[0] == "rel":
            bound = target[1] * abs(float(a))
        elif target[0] == "pp":
            bound = target[1]
        else:
            bound = max(target[1] * abs(float(a)), target[2])  # type: ignore[misc]
        checks[name] = {"physics": a, "surrogate": b, "difference": diff, "bound": bound,
                        "pass": abs(diff) <= bound + 1e-12}
    return checks
