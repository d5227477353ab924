"""The whole brake module: pedal simulator, brake characteristic, boost controller and actuator.

Per 1 kHz sample ``k``: the module reads its sensors (pedal travel, mc pressure, system
pressure -- with the additive sensor errors passed in), computes ``pressure_demand`` and
``plunger_cmd``, then advances the actuator by one sample holding the command. Signals sampled at
``k`` therefore describe the state at ``t_k``; the command acts from ``t_k`` on.
"""

from __future__ import annotations

from ..units import SAMPLE_TIME
from .actuator import ActuatorPlant
from .controller import ModuleController
from .params import PlantParams
from .pedal import BrakeCharacteristic, PedalSimulator

__all__ = ["BrakeModule"]


class BrakeModule:
    """Brake module driven by pedal travel.

    Parameters
    ----------
    params : PlantParams, optional
        Plant parameters; defaults to ``PlantParams()``.

    Attributes
    ----------
    actuator : ActuatorPlant
        The actuator (its outputs give pressure, volume, position, current).
    mc_pressure, pressure_demand, plunger_cmd : float
        Values computed by the last :meth:`step` (bar, bar, mm).
    """

    def __init__(self, params: PlantParams | None = None) -> None:
        self.params = params if params is not None else PlantParams()
        self.actuator = ActuatorPlant(self.params)
        self.pedal = PedalSimulator(self.params)
        self.characteristic = BrakeCharacteristic(self.params)
        self.controller = ModuleController(self.params)
        self.mc_pressure = 0.0
        self.pressure_demand = 0.0
        self.plunger_cmd = 0.0

    def reset(self) -> None:
        """Return every block to rest."""
        self.actuator.reset()
        self.pedal.reset()
        self.characteristic.reset()
        self.controller.reset()
        self.mc_pressure = 0.0
        self.pressure_demand = 0.0
        self.plunger_cmd = 0.0

    def step(
        self,
        pedal_travel_mm: float,
        sample_time: float = SAMPLE_TIME,
        pedal_error_mm: float = 0.0,
        mc_error_bar: float = 0.0,
        pressure_error_bar: float = 0.0,
    ) -> None:
        """Run one controller sample and advance the actuator by ``sample_time``.

        Parameters
        ----------
        pedal_travel_mm : float
            True pedal travel in mm.
        sample_time : float
            Sample time in s.
        pedal_error_mm, mc_error_bar, pressure_error_bar : float
            Additive errors of the pedal-travel, mc-pressure and system-pressure sensors seen
            by the module's software (0 for an ideal module).
        """
        mc = self.pedal.update(pedal_travel_mm)
        demand = self.characteristic.update(
            pedal_travel_mm + pedal_error_mm, mc + mc_error_bar, sample_time
        )
        cmd = self.controller.update(
            demand, self.actuator.actuator_pressure + pressure_error_bar, sample_time
        )
        self.mc_pressure = mc
        self.pressure_demand = demand
        self.plunger_cmd = cmd
        self.actuator.step(cmd, sample_time)
