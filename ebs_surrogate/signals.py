"""The signal table: names, units and meanings shared by every stage."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Signal", "SIGNALS", "SIGNAL_NAMES", "unit_of"]


@dataclass(frozen=True)
class Signal:
    """One named signal of the brake module.

    Parameters
    ----------
    name : str
        Column name used in every data file, model file and FMU.
    unit : str
        Unit string (``"mm"``, ``"bar"``, ``"cm3"``, ``"A"``).
    description : str
        What the signal means.
    """

    name: str
    unit: str
    description: str


_TABLE = (
    Signal("pedal_travel", "mm", "driver pedal travel (sensor)"),
    Signal("mc_pressure", "bar", "master-cylinder / pedal-simulator pressure caused by the driver"),
    Signal("pressure_demand", "bar", "the module's target pressure (internal)"),
    Signal("plunger_cmd", "mm", "plunger position command from the boost controller"),
    Signal("plunger_position", "mm", "plunger travel (from the rotor position sensor)"),
    Signal("actuator_volume", "cm3", "fluid volume displaced by the plunger"),
    Signal("actuator_pressure", "bar", "system (plunger chamber) pressure (sensor)"),
    Signal("motor_current", "A", "motor current"),
)

#: Signals by name, in the order of the signal table in ``docs/reference_plant.md``
#: (``time`` is not a signal).
SIGNALS: dict[str, Signal] = {s.name: s for s in _TABLE}
#: Signal names in table order.
SIGNAL_NAMES: tuple[str, ...] = tuple(SIGNALS)


def unit_of(name: str) -> str:
    """Return the unit of a known signal, or ``""`` for an unknown one."""
    sig = SIGNALS.get(name)
    return sig.unit if sig is not None else ""
