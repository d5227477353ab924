"""Fidelity envelope: does the surrogate give the same controller verdict as the reference plant?

:func:`run_fidelity` (behind ``ebs-surrogate fidelity``) runs one controller against a surrogate
plant FMU and a reference plant (the in-process physics plant, or another FMU) on

* the shipped scenarios, scored against :data:`~ebs_surrogate.closedloop.job.FIDELITY_TARGETS`
  (rise time and t90 within 10 %, overshoot within 2 points, RMS tracking error within 20 % or
  0.5 bar) and against each scenario's own limits (the surrogate's verdict on each must be the
  reference's: a limit passed by one plant only is a miss either way);
* an envelope grid (:class:`EnvelopeGrid`): steps and releases between held levels and ramps at
  several rates.  A step cell is *within* when t90 is within 10 % and overshoot within 2 points.

Targets (:data:`ENVELOPE_TARGETS`): every scenario target met, ≥ 95 % of the step cells within,
no surrogate run below −1 bar.  Each plant is instantiated once and reset between runs.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DataError, FmuError, naming_argument
from ..fmu.host import parse_map
from ..units import SAMPLE_TIME
from .controller_io import ControllerSource, open_controller
from .envelope import (
    COARSE_GRID,
    ENVELOPE_TARGETS,
    FULL_GRID,
    GRIDS,
    EnvelopeGrid,
    _num,
    cell_misses,
    compare_cell,
)
from .fidelity_summary import summarise
from .harness import ClosedLoopResult, FmuPlant, PhysicsPlant, Plant, run_closed_loop
from .job import at_sample_time, check_seed, evaluate, fidelity_checks
from .plant_io import PLANT_ROLES, plant_file
from .scenario_model import Scenario
from .surrogate_file import beyond_data, surrogate_data_top, surrogate_limits, surrogate_model
from .watchdog import Stuck, TimeLimit, opening, time_limit

# The grid and the cell scores live in .envelope; they are imported from here as before.
__all__ = [
    "EnvelopeGrid",
    "FULL_GRID",
    "COARSE_GRID",
    "GRIDS",
    "ENVELOPE_TARGETS",
    "cell_misses",
    "run_fidelity",
    "check_inputs",
    "compare_cell",
    "surrogate_model",
    "surrogate_limits",
    "surrogate_data_top",
]


@contextlib.contextmanager
def _reference_plant(reference: str | Path, dt: float) -> Iterator[tuple[Plant, str]]:
    if str(reference) == "physics":
        yield PhysicsPlant(sample_time=dt), "physics"
    else:
        path, names, what = reference_fmu(reference)
        with naming_argument("reference"):
            plant = FmuPlant(path, sample_time=dt, names=names, what=what)
        with plant:
            yield plant, path.name


def _surrogate_plant(path: Path, dt: float) -> FmuPlant:
    # its errors name the option: a controller FMU given as --plant is "--plant x.fmu: missing
    # input `plunger_cmd`; ...", not "FMU x.fmu: ..."
    with naming_argument("surrogate_fmu"):
        return FmuPlant(path, sample_time=dt, what=f"surrogate_fmu {path}")


def reference_fmu(reference: str | Path) -> tuple[Path, dict[str, str], str]:
    """The FMU of a reference plant that is not ``physics``, its variable names and its label.

    Parameters
    ----------
    reference : path-like
        A plant FMU with the harness's variable names, or a plant file (``.toml``: ``fmu`` and
        a ``[map]`` table, as ``closed-loop --plant``) for one with other names.

    Returns
    -------
    tuple of (Path, dict, str)
        The FMU, role -> variable name, and how it is named in messages.

    Raises
    ------
    FmuError
        Naming ``reference``: a missing file, a bad plant file or map.
    """
    text = str(reference)
    if text.endswith(".toml"):
        path, table = plant_file(Path(text), argument="reference")
        with naming_argument("reference"):
            names = parse_map(table, PLANT_ROLES, option=f"reference {text} [map]")
        what = f"reference {text}: fmu {path}"
    else:
        path, names, what = Path(text), dict(PLANT_ROLES), f"reference {text}"
    if not path.is_file():
        raise FmuError(f"{what}: FMU not found (give an .fmu file, a plant .toml or `physics`)",
                       argument="reference")
    return path, names, what


def _run(plant: Plant, controller: ControllerSource, scenario: Scenario, seed: int, label: str
         ) -> ClosedLoopResult:
    # a controller FMU is the same instance in every run: run_closed_loop resets it
    result = run_closed_loop(controller.controller(scenario.sample_time), plant, scenario,
                             seed=seed, plant_name=label)
    if getattr(plant, "extrapolated", False):
        result.info["extrapolated"] = True
    return result


def _run_pair(plants: tuple[Plant, Plant], labels: tuple[str, str], controller: ControllerSource,
              scenario: Scenario, seed: int, stopped: str | None, limit: float | None = None,
              expired: Callable[..., int] | None = None,
              ) -> tuple[ClosedLoopResult, ClosedLoopResult, str | None]:
    """The reference and the surrogate run on ``scenario``, and why later runs are not run.

    Once a plant or controller FMU has answered ``fmi2Fatal``, FMI 2.0 allows no further call
    of it (not even a reset): from then on (``stopped`` set) neither plant is run and both
    results say why.
    Each run has the wall-clock limit ``limit`` (s); if it runs out, ``expired(done, who,
    stuck)`` is called with the results of the pair so far (:func:`~.watchdog.time_limit`).
    """
    done: list[ClosedLoopResult] = []
    for who, plant, label in zip(("reference", "surrogate"), plants, labels, strict=True):
        if stopped is not None:
            done.append(ClosedLoopResult.not_run(stopped, scenario=scenario.name, plant=label,
                                                 controller=controller.spec))
            continue
        with time_limit(limit, None if expired is None
                        else functools.partial(expired, list(done), who)):
            done.append(_run(plant, controller, scenario, seed, label))
        if controller.fatal:  # the other plant's run would need the controller too
            stopped = f"not run: the controller FMU returned fmi2Fatal in `{scenario.name}`"
    ref, sur = done
    for who, plant in zip(("reference", "surrogate"), plants, strict=True):
        if stopped is None and getattr(plant, "fatal", False):
            stopped = f"not run: the {who} plant FMU returned fmi2Fatal in `{scenario.name}`"
    return ref, sur, stopped


def _held(result: ClosedLoopResult, limits: dict[str, tuple[float, float]]) -> bool:
    """Whether an output limit held the surrogate at some sample of ``result``."""
    for name, (lo, hi) in limits.items():
        y = result.outputs.get(name)
        if y is not None and np.any((np.asarray(y) == lo) | (np.asarray(y) == hi)):
            return True
    return False


def _limits_passed_only_by(who: str, ref: dict[str, Any], sur: dict[str, Any]
                           ) -> dict[str, Any]:
    """Limits that ``who`` (``"reference"`` or ``"surrogate"``) passes and the other plant fails
    (the verdicts differ), with both values and the bounds."""
    passes, fails = (ref, sur) if who == "reference" else (sur, ref)
    return {name: {"reference": ref["limits"][name]["value"],
                   "surrogate": sur["limits"][name]["value"], "min": lim["min"], "max": lim["max"]}
            for name, lim in passes["limits"].items()
            if lim["pass"] and not fails["limits"][name]["pass"]}


def check_inputs(
    surrogate_fmu: str | Path,
    reference: str | Path,
    scenarios: Sequence[str] | None,
    grid: EnvelopeGrid,
    *,
    seed: int = 0,
) -> tuple[Path, list[Scenario], list[tuple[dict[str, Any], Scenario]], float]:
    """Validate the inputs of :func:`run_fidelity` before anything runs or is written.

    Returns
    -------
    tuple
        Surrogate path, loaded scenarios, grid cases and the common sample time.

    Raises
    ------
    FmuError, ScenarioError, DataError
        Missing FMU, a reference that is the surrogate (or a copy of it), unknown scenario,
        two scenarios of the same name, mixed sample times, a ``seed`` that is not a whole
        number >= 0.  (The controller is checked when :func:`run_fidelity` opens it, before
        the plants.)
    """
    from .suite import collect_scenarios

    check_seed(seed)
    path = Path(surrogate_fmu)
    if not path.is_file():
        hint = ("; the physics plant is the reference (the default), this takes the surrogate's "
                "FMU" if str(surrogate_fmu) == "physics" else "")
        raise FmuError(f"surrogate_fmu {path}: FMU not found{hint}", argument="surrogate_fmu")
    if str(reference) != "physics" and same_content(path, reference_fmu(reference)[0]):
        raise FmuError(f"reference {reference}: is the surrogate FMU {path} itself; a plant "
                       "compared with itself meets every target (give the reference plant)",
                       argument="reference")
    # two scenarios of one name would share an entry of fidelity.json and a figure
    scs = collect_scenarios(scenarios or ()) if scenarios is None or scenarios else []
    cases = grid.scenarios()
    dts = {sc.sample_time for sc in scs} | {sc.sample_time for _, sc in cases}
    if len(dts) > 1:
        first = "the envelope grid" if cases else f"scenario `{scs[0].name}`"
        base = cases[0][1].sample_time if cases else scs[0].sample_time
        odd = next(sc for sc in scs if sc.sample_time != base)
        raise DataError(
            f"scenario {odd.source or odd.name}: `sample_time` {odd.sample_time:g} s differs from "
            f"the {base:g} s of {first}; one fidelity run has one sample time: run it apart"
            + (" (with --grid none)" if cases else ""))
    dt = dts.pop() if dts else SAMPLE_TIME
    return path, scs, cases, dt


def same_content(a: Path, b: Path) -> bool:
    """True if ``a`` and ``b`` are one file, or two files of the same bytes (a copy).

    Parameters
    ----------
    a, b : Path
        Existing files.

    Returns
    -------
    bool
    """
    import filecmp

    return a.samefile(b) or filecmp.cmp(a, b, shallow=False)


@dataclass
class FidelityRun:
    """What :func:`run_fidelity` computed (``doc`` is ``fidelity.json``) and the raw runs."""

    doc: dict[str, Any]
    scenario_runs: dict[str, tuple[ClosedLoopResult, ClosedLoopResult]] = field(
        default_factory=dict)
    #: Folder the job wrote ``fidelity.json``/``fidelity.md`` to (``None`` before writing).
    out_dir: Path | None = None

    @property
    def passed(self) -> bool:
        """Every envelope target met."""
        return bool(self.doc["passed"])

    @property
    def exit_code(self) -> int:
        """0 when every target is met, else 1 (the exit code of ``ebs-surrogate fidelity``)."""
        return 0 if self.passed else 1


def run_fidelity(
    surrogate_fmu: str | Path,
    *,
    reference: str | Path = "physics",
    controller: str = "nominal",
    controller_map: str | Mapping[str, str] | None = None,
    scenarios: Sequence[str] | None = None,
    grid: EnvelopeGrid = FULL_GRID,
    seed: int = 0,
    progress: Any = None,
    ready: Any = None,
    timeout: TimeLimit | None = None,
    timed_out: Callable[[FidelityRun], int] | None = None,
) -> FidelityRun:
    """Run the scenarios and the envelope grid on the surrogate and the reference plant.

    Parameters
    ----------
    surrogate_fmu : path-like
        Surrogate plant FMU (input ``plunger_cmd``, outputs ``actuator_pressure``,
        ``actuator_volume``).
    reference : path-like or ``"physics"``
        Reference plant: the in-process physics plant, or an FMU with the same interface.
    controller : str
        The controller under test, in every form ``closed-loop --controller`` takes:
        ``nominal``, ``detuned``, ``CTRL.fmu``, ``CTRL.toml`` or ``module:function``
        (:func:`~.controller_io.open_controller`).  One with a sample time of its own (an
        FMU's step, a factory's ``sample_time``) runs every scenario and cell at it, and the
        plants with it (``sample_time`` and ``scenario_sample_time`` in the document).
    controller_map : str or mapping, optional
        ``ref=...,measured=...,command=...`` for a controller FMU.
    scenarios : sequence of str, optional
        Scenario names or files (default: every shipped scenario).
    grid : EnvelopeGrid
        Envelope cells (``COARSE_GRID`` for a quick run).
    seed : int
        Measurement-noise seed, the same for both plants.
    progress : callable, optional
        Called with the run's name after each closed-loop case.
    ready : callable, optional
        Called without arguments once the controller and both plants are open (the last input
        check), before the first run.
    timeout : TimeLimit, optional
        Wall-clock limit of each run (none by default).  A run that exceeds it does not
        complete (``timed out: ...``, naming the FMU and its call), the later runs are not run
        (the FMU is stuck in its call and cannot be called again; ``summary.stopped`` says
        so), and the process ends (:func:`~.watchdog.time_limit`) with the code ``timed_out``
        returns (it writes the files), else 1; with exit code 2 if the FMU was stuck in its
        first initialisation.
    timed_out : callable, optional
        Called with the :class:`FidelityRun` of a run that ran out of time, from the watchdog
        thread, before the process ends; returns the exit code.

    Returns
    -------
    FidelityRun
        ``doc``: ``scenarios`` (per scenario: reference and surrogate metrics and limits, the
        fidelity checks, limits only the surrogate fails, ``passed``), ``grid`` (per cell, see
        :func:`compare_cell`), ``summary`` (counts, fractions, lowest pressures) and ``targets``
        (each target's value and verdict), ``passed``.

    Raises
    ------
    FmuError, ScenarioError
        Missing or unusable FMU, unknown scenario or controller, a controller whose sample
        time the plants' step or a scenario's length does not fit (one-line messages).
    """
    path, scs, cases, dt = check_inputs(surrogate_fmu, reference, scenarios, grid, seed=seed)
    doc: dict[str, Any] = {"surrogate": str(surrogate_fmu), "reference": str(reference),
                           "controller": controller, "seed": seed, "sample_time": dt,
                           "scenarios": {}, "grid": {}, "held": {}}
    run = FidelityRun(doc)
    tick = progress if progress is not None else (lambda name: None)
    model = surrogate_model(path)  # the FMU's model file, read once
    limits = surrogate_limits(model)
    doc["surrogate_limits"] = {name: {"lower": _num(lo), "upper": _num(hi)}
                               for name, (lo, hi) in limits.items()}
    top = surrogate_data_top(model)
    doc["surrogate_data_top_pressure"] = top
    # every run in order: (entry of doc, name, scenario, grid cell)
    jobs: list[tuple[str, str, Scenario, dict[str, Any] | None]] = [
        *(("scenarios", sc.name, sc, None) for sc in scs),
        *(("grid", desc["cell"], sc, desc) for desc, sc in cases),
        *(("held", sc.name, sc, None) for sc in grid.held_scenarios())]
    ctrl: ControllerSource | None = None  # opened with the plants

    def record(job: tuple[str, str, Scenario, dict[str, Any] | None],
               r_ref: ClosedLoopResult, r_sur: ClosedLoopResult) -> None:
        key, name, sc, desc = job
        if desc is None:
            doc[key][name] = _score_scenario(r_ref, r_sur, sc, top, limits)
            run.scenario_runs[name] = (r_ref, r_sur)
        else:
            doc[key][name] = {**desc, **compare_cell(r_ref, r_sur, sc),
                              "demand_beyond_data": beyond_data(sc, top),
                              "surrogate_limited": _held(r_sur, limits)}
        tick(name)

    def finish(stopped: str | None) -> FidelityRun:
        summarise(doc)
        doc["summary"]["stopped"] = stopped
        return run

    def expired(i: int, done: list[ClosedLoopResult], who: str, stuck: Stuck) -> int:
        """Run ``i`` ran out of time (``who``'s, after the ``done`` ones of its pair): it did
        not complete, the later runs are not run."""
        assert timeout is not None
        _, name, sc, _ = jobs[i]
        stuck.refuse_first(timeout, sc.duration)
        hung = (stuck.who if (stuck.who or "").startswith("controller")
                else f"the {who} plant FMU {labels[len(done)]}")
        message = stuck.message(timeout, sc.duration, who=hung)
        stopped = f"not run: {hung} stopped answering in `{name}` and cannot be called again"
        results = [*done, ClosedLoopResult.not_run(f"timed out: {message}", scenario=sc.name,
                                                    plant=labels[len(done)],
                                                    controller=controller)]
        if len(results) < 2:  # the reference hung: the surrogate is not run either
            results.append(ClosedLoopResult.not_run(stopped, scenario=sc.name, plant=labels[1],
                                                    controller=controller))
        record(jobs[i], results[0], results[1])
        assert ctrl is not None
        for job in jobs[i + 1:]:
            r_ref, r_sur, _ = _run_pair(plants, labels, ctrl, job[2], seed, stopped)
            record(job, r_ref, r_sur)
        run = finish(f"timed out in `{name}`: {message}; the later runs were not run")
        return timed_out(run) if timed_out is not None else run.exit_code

    stopped: str | None = None
    with contextlib.ExitStack() as stack:
        with opening(timeout):
            ctrl = stack.enter_context(open_controller(controller,
                                                       controller_map=controller_map))
            run_dt = ctrl.controller(dt).sample_time
            if run_dt != dt:  # every run at the controller's sample time, as closed-loop does
                jobs = [(key, name, at_sample_time(sc, run_dt), desc)
                        for key, name, sc, desc in jobs]
                for job in jobs:
                    job[2].check_length()
                doc["sample_time"], doc["scenario_sample_time"] = run_dt, dt
            ref_plant, ref_label = stack.enter_context(_reference_plant(reference, run_dt))
            sur_plant = stack.enter_context(_surrogate_plant(path, run_dt))
        plants, labels = (ref_plant, sur_plant), (ref_label, path.name)
        if ready is not None:
            ready()
        for i, job in enumerate(jobs):
            limit = None if timeout is None else timeout.seconds(job[2].duration)
            r_ref, r_sur, stopped = _run_pair(
                plants, labels, ctrl, job[2], seed, stopped, limit,
                functools.partial(expired, i))
            record(job, r_ref, r_sur)
    return finish(stopped)


def _score_scenario(r_ref: ClosedLoopResult, r_sur: ClosedLoopResult, sc: Scenario,
                    top: float | None, limits: dict[str, tuple[float, float]]
                    ) -> dict[str, Any]:
    """A scenario's (or held step's) entry of ``fidelity.json``: both plants' metrics and
    limits, the fidelity checks, the limits only one plant passes, and ``passed``."""
    e_ref, e_sur = evaluate(r_ref, sc), evaluate(r_sur, sc)
    checks = {name: {"reference": c.pop("physics"), **c} for name, c in
              fidelity_checks(e_ref["metrics"], e_sur["metrics"]).items()}
    lost = _limits_passed_only_by("reference", e_ref, e_sur)
    gained = _limits_passed_only_by("surrogate", e_ref, e_sur)  # it hides a failure
    return {
        "reference": e_ref,
        "surrogate": e_sur,
        "reference_completed": r_ref.ok,
        "surrogate_completed": r_sur.ok,
        "surrogate_extrapolated": bool(r_sur.info.get("extrapolated", False)),
        "demand_beyond_data": beyond_data(sc, top),
        "surrogate_limited": _held(r_sur, limits),
        "reference_min_pressure": _num(np.min(r_ref.pressure)) if r_ref.n_samples else None,
        "surrogate_min_pressure": _num(np.min(r_sur.pressure)) if r_sur.n_samples else None,
        "fidelity": checks,
        "limits_failed_by_surrogate_only": lost,
        "limits_passed_by_surrogate_only": gained,
        "passed": bool(r_sur.ok and not lost and not gained
                       and all(c["pass"] for c in checks.values())),
    }
