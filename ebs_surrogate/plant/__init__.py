"""Reference brake module (physics plant): parameters, actuator, module, maneuvers, data sets."""

from __future__ import annotations

from .actuator import STATE_NAMES, ActuatorPlant
from .controller import ModuleController
from .generate import (
    DEFAULT_SETS,
    EXPERIMENTS,
    IDENT_SETS,
    generate_default,
    generate_ident,
    generate_steps,
    simulate_actuator,
    simulate_module,
    simulate_pressure_demand,
)
from .maneuvers import MANEUVER_KINDS, pedal_profile
from .module import BrakeModule
from .params import PlantParams, volume_demand_m3
from .pedal import BrakeCharacteristic, PedalSimulator

__all__ = [
    "ActuatorPlant",
    "ModuleController",
    "BrakeCharacteristic",
    "BrakeModule",
    "DEFAULT_SETS",
    "EXPERIMENTS",
    "IDENT_SETS",
    "MANEUVER_KINDS",
    "PedalSimulator",
    "PlantParams",
    "STATE_NAMES",
    "generate_default",
    "generate_ident",
    "generate_steps",
    "pedal_profile",
    "simulate_actuator",
    "simulate_module",
    "simulate_pressure_demand",
    "volume_demand_m3",
]
