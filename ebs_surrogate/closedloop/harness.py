"""Closed-loop co-simulation of a boost controller with a plant, one controller sample at a time.

The loop (:func:`run_closed_loop`) is written once against the small
:class:`~ebs_surrogate.closedloop.plants.Plant` protocol; at sample ``k`` (time
``k sample_time``) it reads the plant outputs, forms the measurement (delayed by
``delay_samples`` and with seeded Gaussian noise), updates the controller, applies the command and
advances the plant by ``sample_time``.  Plants:

* :class:`~ebs_surrogate.closedloop.fmu_plant.FmuPlant` -- any FMI 2.0 co-simulation FMU with
  input ``plunger_cmd`` (mm) and outputs ``actuator_pressure`` (bar), ``actuator_volume``
  (cm3) -- or other names and units, mapped and converted exactly -- stepped through fmpy
  ``FMU2Slave`` (:mod:`ebs_surrogate.fmu.host`);
* :class:`~ebs_surrogate.closedloop.plants.PhysicsPlant` -- the in-process
  :class:`ebs_surrogate.plant.ActuatorPlant`;
* :class:`~ebs_surrogate.closedloop.plants.NarxPlant` -- an in-process surrogate model
  (:class:`ebs_surrogate.runtime.narx.FreeRun`).

A plant step that fails (an FMU returning Discard, Error or Fatal) raises
:class:`PlantStepError`, a controller that cannot compute a command raises
:class:`ControllerStepError`; a non-finite command (from any controller) and a non-finite plant
output are failures too.  Either way the loop stops, keeps the samples so far and reports the
run as failed, naming the controller or the plant.  The samples become a
:class:`~ebs_surrogate.closedloop.loop_result.ClosedLoopResult` after the run.

The plant and controller classes are importable from here as well as from their own modules.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

import numpy as np

from ..errors import ScenarioError
from ..fmu.calls import status_label
from .fmu_plant import FmuPlant
from .loop_result import ClosedLoopResult, assemble_result
from .plants import INPUT, OUTPUTS, NarxPlant, PhysicsPlant, Plant, PlantStepError
from .scenario_model import Scenario

__all__ = [
    "Plant",
    "Controller",
    "PlantStepError",
    "ControllerStepError",
    "ClosedLoopResult",
    "FmuPlant",
    "PhysicsPlant",
    "NarxPlant",
    "run_closed_loop",
    "INPUT",
    "OUTPUTS",
]


class ControllerStepError(RuntimeError):
    """A controller could not compute a command (an FMU step failed, a non-finite command...).

    ``command`` is what the controller returned, if it returned anything (recorded in the
    result); ``status`` is the FMI status of a controller FMU's failed call (3 otherwise).
    """

    def __init__(self, message: str, *, command: float | None = None, status: int = 3) -> None:
        super().__init__(message)
        self.command = command
        self.status = int(status)


_INF = math.inf


class Controller(Protocol):
    """What the loop needs of a controller (e.g. :class:`~.controllers.BoostController`).

    A controller may also offer ``update_function``, read after :meth:`reset`: a callable
    equal to :meth:`update` that the loop calls instead (one Python call less per sample).
    """

    @property
    def sample_time(self) -> float:
        """The controller's sample time in s: the loop runs at it."""
        ...

    def reset(self) -> None:
        """Return to the initial state, before a run."""
        ...

    def update(self, reference_bar: float, measured_bar: float) -> float:
        """One sample: the plunger command (mm) for the reference and measured pressure (bar)."""
        ...


def run_closed_loop(
    controller: Controller,
    plant: Plant,
    scenario: Scenario,
    *,
    seed: int = 0,
    plant_name: str = "",
) -> ClosedLoopResult:
    """Run ``scenario`` with ``controller`` closing the loop around ``plant``.

    Parameters
    ----------
    controller : Controller
        Reset before the run; its ``sample_time`` must equal ``scenario.sample_time``.
    plant : Plant
        Reset before the run; stepped once per controller sample (through its
        ``step_function`` if it has one, see :class:`~.plants.Plant`).
    scenario : Scenario
        Reference, duration, noise and measurement delay.
    seed : int
        Seed of the measurement noise (``numpy.random.default_rng(seed)``).
    plant_name : str
        Label stored in the result.

    Returns
    -------
    ClosedLoopResult
        ``ok`` is False (and the samples up to the failure are kept) if the plant or the
        controller failed a step or gave a non-finite value; with no samples if the
        controller's ``reset()`` failed (:class:`ControllerStepError`) or the plant's did
        (:class:`~.plants.PlantStepError`: an FMU that refuses a re-initialisation).

    Raises
    ------
    ScenarioError
        If the controller and scenario sample times differ.
    """
    dt = scenario.sample_time
    if not math.isclose(controller.sample_time, dt, rel_tol=1e-9, abs_tol=0.0):
        raise ScenarioError(
            f"scenario `{scenario.name}` asks for sample_time {dt:g} s but the controller runs "
            f"at {controller.sample_time:g} s"
        )
    n = scenario.n_samples
    time = scenario.time()
    ref = scenario.reference_signal(time)
    noise = np.random.default_rng(seed).normal(0.0, 1.0, n) * scenario.noise_rms
    # The loop runs on Python floats and lists (numpy scalar indexing and stores cost more than
    # the arithmetic at one sample) with every callable bound to a local.
    ref_l: list[float] = ref.tolist()
    noise_l: list[float] = noise.tolist()
    try:
        controller.reset()
    except ControllerStepError as exc:  # a user's controller whose reset() raised
        return ClosedLoopResult.not_run(f"controller reset failed: {exc}",
                                        scenario=scenario.name, plant=plant_name,
                                        controller=_name(controller))
    try:
        p, v = plant.reset()
    except PlantStepError as exc:  # a plant FMU that refuses a re-initialisation
        return ClosedLoopResult.not_run(f"plant re-initialisation failed: {exc}",
                                        scenario=scenario.name, plant=plant_name,
                                        controller=_name(controller))
    update: Callable[[float, float], float] = getattr(controller, "update_function",
                                                      controller.update)
    step: Callable[[float], tuple[float, float]] = getattr(plant, "step_function", plant.step)
    delay = scenario.delay_samples
    # hist[k] is the pressure `delay` samples before sample k (the initial one before that);
    # the pressure trace is hist[delay:]
    hist: list[float] = [p] * delay
    cmd: list[float] = []
    v_out: list[float] = []
    meas: list[float] = []
    add_p, add_v, add_m, add_u = hist.append, v_out.append, meas.append, cmd.append
    controller_name = _name(controller)
    failure: tuple[int, int, str] | None = _non_finite_output(p, v, plant_name,
                                                               "after initialisation", 0)
    if failure is not None:  # the one row: the plant's outputs, no measurement, no command
        add_p(p)
        add_v(v)
        add_m(math.nan)
        add_u(math.nan)
    for k in range(n if failure is None else 0):
        add_p(p)
        add_v(v)
        m = hist[k] + noise_l[k]
        add_m(m)
        try:
            u = update(ref_l[k], m)
        except ControllerStepError as exc:
            add_u(math.nan if exc.command is None else exc.command)
            failure = (k, exc.status, f"controller step at t = {time[k]:.3f} s failed: {exc}")
            break
        add_u(u)
        if not -_INF < u < _INF:  # nan fails both comparisons
            who = (controller_name if controller_name.lower().startswith("controller")
                   else f"the controller {controller_name}")  # not "the controller controller"
            failure = (k, 3, f"controller step at t = {time[k]:.3f} s failed: {who} returned "
                       f"a non-finite command {u}")
            break
        try:
            p, v = step(u)
        except PlantStepError as exc:
            failure = (k, exc.status, f"plant step at t = {time[k]:.3f} s failed "
                       f"({status_label(exc.status)}): {exc}")
            break
        if not (-_INF < p < _INF and -_INF < v < _INF):
            failure = _non_finite_output(p, v, plant_name, f"at t = {time[k]:.3f} s", k)
            break
    return assemble_result(
        time, ref, (cmd, hist[delay:], v_out, meas), failure, scenario=scenario.name,
        plant=plant_name, controller=controller_name,
    )


def _name(controller: Controller) -> str:
    return str(getattr(controller, "name", type(controller).__name__))


def _non_finite_output(p: float, v: float, plant: str, when: str, k: int
                       ) -> tuple[int, int, str] | None:
    """The failure of a plant whose outputs ``p`` (pressure) or ``v`` (volume) are not finite."""
    bad = [f"{name} = {value}" for name, value in zip(OUTPUTS, (p, v), strict=True)
           if not math.isfinite(value)]
    if not bad:
        return None
    return (k, 3, f"plant step {when} failed: the plant{f' {plant}' if plant else ''} gave a "
            f"non-finite output ({', '.join(bad)})")
