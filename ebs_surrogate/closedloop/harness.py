"""Closed-loop co-simulation of a boost controller with a plant, one controller sample at a time.

The loop (:func:`run_closed_loop`) is written once against the small :class:`Plant` protocol; at
sample ``k`` (time ``k sample_time``) it reads the plant outputs, forms the measurement (delayed by
``delay_samples`` and with seeded Gaussian noise), updates the controller, applies the command and
advances the plant by ``sample_time``.  Plants:

* :class:`FmuPlant` -- any FMI 2.0 co-simulation FMU with input ``plunger_cmd`` (mm) and outputs
  ``actuator_pressure`` (bar), ``actuator_volume`` (cm3) -- or other names and units, mapped
  and converted exactly -- stepped through fmpy ``FMU2Slave`` (:mod:`ebs_surrogate.fmu.host`);
* :class:`PhysicsPlant` -- the in-process :class:`ebs_surrogate.plant.ActuatorPlant`;
* :class:`NarxPlant` -- an in-process surrogate model (:class:`ebs_surrogate.narx.FreeRun`).

A plant step that fails (an FMU returning Discard or Error) raises :class:`PlantStepError`, a
controller that cannot compute a command raises :class:`ControllerStepError`; either way the loop
stops, keeps the samples so far and reports the run as failed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ..errors import FmuError, ScenarioError
from ..fmu.host import CoSimFmu, FmuCallError, Port
from ..signals import unit_of
from ..units import SAMPLE_TIME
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

#: Plant input every plant must accept.
INPUT = "plunger_cmd"
#: Plant outputs every plant must provide, in the order :meth:`Plant.step` returns them.
OUTPUTS = ("actuator_pressure", "actuator_volume")
_STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")


class PlantStepError(RuntimeError):
    """A plant could not complete a step; ``status`` is the FMI status code (2 = Discard)."""

    def __init__(self, message: str, status: int = 3) -> None:
        super().__init__(message)
        self.status = int(status)


class ControllerStepError(RuntimeError):
    """A controller could not compute a command (an FMU step failed, a non-finite command...)."""


class Plant(Protocol):
    """What the loop needs of a plant (inputs in mm, outputs in bar and cm3)."""

    def reset(self) -> tuple[float, float]:
        """Return to the initial state; return ``(pressure, volume)`` at time 0."""
        ...

    def step(self, plunger_cmd_mm: float) -> tuple[float, float]:
        """Hold the command over one sample; return ``(pressure, volume)`` at its end.

        Raises :class:`PlantStepError` if the step fails.
        """
        ...


class Controller(Protocol):
    """What the loop needs of a controller (e.g. :class:`~.controllers.BoostController`)."""

    @property
    def sample_time(self) -> float: ...

    def reset(self) -> None: ...

    def update(self, reference_bar: float, measured_bar: float) -> float: ...


@dataclass
class ClosedLoopResult:
    """Samples of one closed-loop run (one row per controller sample).

    Attributes
    ----------
    time : ndarray of shape (n,)
        Sample times (s).
    reference : ndarray of shape (n,)
        Pressure demand (bar).
    command : ndarray of shape (n,)
        Plunger command (mm) applied from each sample time on.
    outputs : dict of str to ndarray of shape (n,)
        True plant outputs at each sample time: ``actuator_pressure`` (bar),
        ``actuator_volume`` (cm3).
    measured : ndarray of shape (n,)
        Pressure the controller saw (delayed, noisy; bar).
    statuses : ndarray of int of shape (n,)
        Status of the plant step started at each sample (0 ok, 1 warning, 2 discard, 3 error).
    ok : bool
        True if the run completed every sample.
    message : str
        Why it stopped, or ``"completed"``.
    scenario : str
        Scenario name.
    plant : str
        Plant description.
    controller : str
        Controller name.
    """

    time: np.ndarray
    reference: np.ndarray
    command: np.ndarray
    outputs: dict[str, np.ndarray]
    measured: np.ndarray
    statuses: np.ndarray
    ok: bool
    message: str
    scenario: str = ""
    plant: str = ""
    controller: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def pressure(self) -> np.ndarray:
        """``outputs["actuator_pressure"]`` (bar)."""
        return self.outputs["actuator_pressure"]

    @property
    def n_samples(self) -> int:
        """Number of recorded samples."""
        return int(self.time.size)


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
        Reset before the run; stepped once per controller sample.
    scenario : Scenario
        Reference, duration, noise and measurement delay.
    seed : int
        Seed of the measurement noise (``numpy.random.default_rng(seed)``).
    plant_name : str
        Label stored in the result.

    Returns
    -------
    ClosedLoopResult
        ``ok`` is False (and the samples up to the failure are kept) if the plant failed a step.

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
    # the arithmetic at one sample); the arrays are built once at the end.
    ref_l: list[float] = ref.tolist()
    noise_l: list[float] = noise.tolist()
    cmd: list[float] = []
    p_out: list[float] = []
    v_out: list[float] = []
    meas: list[float] = []
    status = np.zeros(n, dtype=np.int8)

    controller.reset()
    p, v = plant.reset()
    delay = scenario.delay_samples
    ok, message, last = True, "completed", n
    update, step = controller.update, plant.step
    add_p, add_v, add_m, add_u = p_out.append, v_out.append, meas.append, cmd.append
    for k in range(n):
        add_p(p)
        add_v(v)
        # the measurement is the pressure `delay` samples ago (the initial one before that)
        m = p_out[k - delay if k >= delay else 0] + noise_l[k]
        add_m(m)
        try:
            u = update(ref_l[k], m)
        except ControllerStepError as exc:
            status[k] = 3
            ok, last = False, k + 1
            message = f"controller step at t = {time[k]:.3f} s failed: {exc}"
            add_u(0.0)
            break
        add_u(u)
        try:
            p, v = step(u)
        except PlantStepError as exc:
            status[k] = exc.status
            ok, last = False, k + 1
            label = _STATUS[exc.status] if 0 <= exc.status < len(_STATUS) else str(exc.status)
            message = f"plant step at t = {time[k]:.3f} s failed ({label}): {exc}"
            break
    sl = slice(0, last)
    return ClosedLoopResult(
        time=time[sl].copy(),
        reference=ref[sl].copy(),
        command=np.array(cmd, dtype=float),
        outputs={OUTPUTS[0]: np.array(p_out, dtype=float),
                 OUTPUTS[1]: np.array(v_out, dtype=float)},
        measured=np.array(meas, dtype=float),
        statuses=status[sl].copy(),
        ok=ok,
        message=message,
        scenario=scenario.name,
        plant=plant_name,
        controller=str(getattr(controller, "name", type(controller).__name__)),
    )


class PhysicsPlant:
    """In-process physics plant (:class:`ebs_surrogate.plant.ActuatorPlant`) as a :class:`Plant`.

    Parameters
    ----------
    sample_time : float
        Step (s).
    params : PlantParams, optional
        Plant parameters.
    """

    def __init__(self, sample_time: float = SAMPLE_TIME, params: Any = None) -> None:
        from ..plant.actuator import ActuatorPlant

        self.sample_time = float(sample_time)
        self._plant = ActuatorPlant(params)

    def _read(self) -> tuple[float, float]:
        out = self._plant.outputs()
        return float(out["actuator_pressure"]), float(out["actuator_volume"])

    def reset(self) -> tuple[float, float]:
        """Return to rest; outputs at time 0."""
        self._plant.reset()
        return self._read()

    def step(self, plunger_cmd_mm: float) -> tuple[float, float]:
        """Advance by ``sample_time`` holding the command (mm)."""
        self._plant.step(plunger_cmd_mm, self.sample_time)
        return self._read()


class NarxPlant:
    """In-process surrogate model (free run of a :class:`~ebs_surrogate.narx.NarxModel`).

    The model must have the single input ``plunger_cmd`` and the outputs of :data:`OUTPUTS`
    (in any order, others allowed).
    """

    def __init__(self, model: Any, *, clamp: bool = False) -> None:
        from ..runtime.narx import FreeRun

        st = model.structure
        missing = [s for s in OUTPUTS if s not in st.outputs]
        if tuple(st.inputs) != (INPUT,) or missing:
            raise FmuError(
                f"model `{model.name}` maps {list(st.inputs)} -> {list(st.outputs)}; a plant "
                f"needs input `{INPUT}` and outputs {list(OUTPUTS)}"
            )
        self.sample_time = float(model.sample_time)
        self._run = FreeRun(model, clamp=clamp)
        self._ip = st.outputs.index(OUTPUTS[0])
        self._iv = st.outputs.index(OUTPUTS[1])
        self._u = np.zeros(1)

    def reset(self) -> tuple[float, float]:
        """Back to the model's initial outputs."""
        self._run.reset()
        y = self._run.outputs
        return float(y[self._ip]), float(y[self._iv])

    def step(self, plunger_cmd_mm: float) -> tuple[float, float]:
        """One model sample."""
        self._u[0] = plunger_cmd_mm
        y = self._run.step(self._u)
        return float(y[self._ip]), float(y[self._iv])


class FmuPlant:
    """An FMI 2.0 co-simulation FMU as a :class:`Plant`, stepped through fmpy ``FMU2Slave``.

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file.
    sample_time : float
        Controller sample time (s).  If the FMU states a DefaultExperiment ``stepSize``,
        ``sample_time`` must be a whole multiple of it (the FMU is then stepped that many times
        per sample).
    names : mapping of str to str, optional
        FMU variable of each harness signal (``plunger_cmd``, ``actuator_pressure``,
        ``actuator_volume``); unmapped signals use their own name.  Units declared in the model
        description are converted exactly to mm, bar and cm3 (:mod:`ebs_surrogate.units`).
    what : str, optional
        How the FMU is named in messages (default ``FMU <path>``).

    Raises
    ------
    FmuError
        Unreadable FMU, not FMI 2.0 co-simulation, missing or wrongly declared variables, units
        that cannot be converted (all listed at once), or a step size that cannot work with
        ``sample_time``.

    Notes
    -----
    Use as a context manager or call :meth:`close` to free the instance and the unpacked files.
    The FMU is instantiated once; :meth:`reset` re-initialises it (``fmi2Reset``) for the next run.
    """

    def __init__(self, path: str | Path, *, sample_time: float = SAMPLE_TIME,
                 names: Mapping[str, str] | None = None, what: str | None = None) -> None:
        self.path = Path(path)
        ports = [Port(INPUT, "input", unit_of(INPUT))]
        ports += [Port(name, "output", unit_of(name)) for name in OUTPUTS]
        host = CoSimFmu(path, ports, names or {}, what=what or f"FMU {self.path}",
                        instance_name="plant")
        self._host = host
        try:
            self.sample_time = float(sample_time)
            self.substeps = host.substeps(self.sample_time)
        except FmuError:
            host.close()
            raise
        self.model_description = host.model_description
        self.names = {role: names.get(role, role) if names else role
                      for role in (INPUT, *OUTPUTS)}
        self._fmu: Any = host.fmu
        self._cin = host.conversions[INPUT]
        self._cout = [host.conversions[name] for name in OUTPUTS]
        self._scaled = not all(c.identity for c in (self._cin, *self._cout))
        extra = host.variables.get("extrapolating")
        flags = ["extrapolating"] if extra is not None and extra.type == "Boolean" else []
        calls = host.real_calls([INPUT], list(OUTPUTS), flags)
        self._calls = calls
        self._bound = calls.bound()
        self._has_flag = bool(flags)
        self._t = 0.0
        self._k = 0
        self.extrapolated = False

    def __enter__(self) -> FmuPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Terminate and free the FMU instance and delete the unpacked files."""
        self._fmu = None
        self._host.close()

    def _outputs(self) -> tuple[float, float]:
        calls = self._calls
        y = calls.get_outputs()
        if self._has_flag and calls.get_flags()[0]:
            self.extrapolated = True
        if self._scaled:
            return self._cout[0].forward(y[0]), self._cout[1].forward(y[1])
        return y[0], y[1]

    def reset(self) -> tuple[float, float]:
        """(Re-)initialise the FMU at time 0; outputs after initialisation."""
        self._host.initialise()
        self._fmu = self._host.fmu
        self._t = 0.0
        self._k = 0
        self.extrapolated = False
        try:
            return self._outputs()
        except FmuCallError as exc:
            raise FmuError(f"{self._host.what}: {exc}") from None

    def step(self, plunger_cmd_mm: float) -> tuple[float, float]:
        """Set ``plunger_cmd`` and call ``doStep`` (``substeps`` times); read the outputs.

        The C functions of :class:`~ebs_surrogate.fmu.host.RealCalls` are called here
        directly (:meth:`RealCalls.bound`): a method call per FMI call costs as much as the
        native FMU's step.  Every status is checked.
        """
        set_real, do_step, get_real, get_flags = self._bound
        calls = self._calls
        calls.u[0] = (self._cin.backward(float(plunger_cmd_mm)) if self._scaled
                      else float(plunger_cmd_mm))
        st = set_real()
        if st > 1:
            self._failed("fmi2SetReal", st)
        h = self.sample_time / self.substeps
        t = calls.t
        calls.h.value = h
        for _ in range(self.substeps):
            t.value = self._t
            st = do_step()
            if st > 1:
                self._failed("fmi2DoStep", st)
            self._k += 1
            self._t = self._k * h
        st = get_real()
        if st > 1:
            self._failed("fmi2GetReal", st)
        y = calls.y
        if self._has_flag:
            st = get_flags()
            if st > 1:
                self._failed("fmi2GetBoolean", st)
            if calls.f[0]:
                self.extrapolated = True
        if self._scaled:
            return self._cout[0].forward(y[0]), self._cout[1].forward(y[1])
        return y[0], y[1]

    @staticmethod
    def _failed(function: str, status: int) -> None:
        raise PlantStepError(str(FmuCallError(function, status)), status=status)
