"""Signals of the package's own names, brought to the package's units (mm, bar, cm3) on reading.

A file may declare the unit of a column (an MDF4 channel's unit, a CSV's ``manifest.json``).
For a signal the package knows (:mod:`ebs_surrogate.signals`), a declared unit other than the
package's is converted exactly by a power of ten (:mod:`ebs_surrogate.units`: ``kPa`` to
``bar``, ``m`` to ``mm``); a unit that cannot be converted so is refused, naming the file and
the column.  Signals of other names keep their values and their declared units.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

from ..errors import DataError, FmuError
from ..signals import unit_of
from ..units import conversion, same_unit
from .container import Dataset

__all__ = ["to_house_units", "to_units"]


def to_house_units(dataset: Dataset, where: str) -> Dataset:
    """``dataset`` with every known signal in the package's unit (exact powers of ten).

    Raises
    ------
    DataError
        If a known signal declares a unit of another quantity or an unknown unit.
    """
    house = {name: unit_of(name) for name in dataset.units}
    return to_units(dataset, {k: v for k, v in house.items() if v}, where, always=True)


def to_units(dataset: Dataset, target: Mapping[str, str], where: str, *, whose: str = "",
             always: bool = False) -> Dataset:
    """``dataset`` with each signal of ``target`` in its unit there (exact powers of ten).

    A signal whose declared unit is empty takes the target's; one without a target unit keeps
    its own.  ``whose`` ends the message of a refused unit (``" (the model's unit)"``).  Without
    ``always`` the very ``dataset`` is returned when nothing is converted.

    Raises
    ------
    DataError
        If a signal declares a unit that cannot be converted exactly to its target unit.
    """
    signals = dict(dataset.signals)
    units = dict(dataset.units)
    changed = False
    for name, declared in dataset.units.items():
        want = target.get(name, "")
        if not want or not declared.strip() or same_unit(declared, want):
            units[name] = want or declared
            continue
        try:
            conv = conversion(declared, want, variable=f"column `{name}`")
        except FmuError as exc:
            raise DataError(f"{where}: {exc}{whose}") from None
        signals[name] = conv.forward(dataset.signals[name])
        units[name] = want
        changed = True
    if not (changed or always or units != dict(dataset.units)):
        return dataset
    return replace(dataset, signals=signals if changed else dataset.signals, units=units)
