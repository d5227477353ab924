"""What the closed loop needs of a plant, and the two in-process plants.

* :class:`Plant` -- the protocol :func:`ebs_surrogate.closedloop.harness.run_closed_loop` is
  written against: ``reset()`` and ``step(plunger_cmd_mm)``, each returning
  ``(actuator_pressure, actuator_volume)`` in bar and cm3; a failed step raises
  :class:`PlantStepError`;
* :class:`PhysicsPlant` -- the in-process :class:`ebs_surrogate.plant.ActuatorPlant`;
* :class:`NarxPlant` -- an in-process surrogate model (:class:`ebs_surrogate.runtime.narx.FreeRun`).

The FMU plant is :class:`ebs_surrogate.closedloop.fmu_plant.FmuPlant`.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from ..errors import FmuError
from ..units import SAMPLE_TIME

__all__ = ["INPUT", "OUTPUTS", "Plant", "PlantStepError", "PhysicsPlant", "NarxPlant"]

#: Plant input every plant must accept.
INPUT = "plunger_cmd"
#: Plant outputs every plant must provide, in the order :meth:`Plant.step` returns them.
OUTPUTS = ("actuator_pressure", "actuator_volume")


class PlantStepError(RuntimeError):
    """A plant could not complete a step; ``status`` is the FMI status code (2 = Discard)."""

    def __init__(self, message: str, status: int = 3) -> None:
        super().__init__(message)
        self.status = int(status)


class Plant(Protocol):
    """What the loop needs of a plant (inputs in mm, outputs in bar and cm3).

    A plant may also offer ``step_function``, read after :meth:`reset`: a callable equal to
    :meth:`step` that the loop calls instead (one Python call less per sample).
    """

    def reset(self) -> tuple[float, float]:
        """Return to the initial state; return ``(pressure, volume)`` at time 0."""
        ...

    def step(self, plunger_cmd_mm: float) -> tuple[float, float]:
        """Hold the command over one sample; return ``(pressure, volume)`` at its end.

        Raises :class:`PlantStepError` if the step fails.
        """
        ...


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
    """In-process surrogate model (free run of a :class:`~ebs_surrogate.runtime.narx.NarxModel`).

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

    @property
    def guard_count(self) -> int:
        """Samples since the last :meth:`reset` where the free-run guard acted."""
        return self._run.guard_count

    def step(self, plunger_cmd_mm: float) -> tuple[float, float]:
        """One model sample."""
        self._u[0] = plunger_cmd_mm
        y = self._run.step(self._u)
        return float(y[self._ip]), float(y[self._iv])
