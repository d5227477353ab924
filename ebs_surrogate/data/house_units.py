"""Signals of the package's own names, brought to the package's units (mm, bar, cm3) on reading.

A file may declare the unit of a column (an MDF4 channel's unit, a CSV's ``manifest.json``).
For a signal the package knows (:mod:`ebs_surrogate.signals`), a declared unit other than the
package's is converted exactly by a power of ten (:mod:`ebs_surrogate.units`: ``kPa`` to
``bar``, ``m`` to ``mm``); a unit that cannot be converted so is refused, naming the file and
the column.  Signals of other names keep their values and their declared units.
"""

from __future__ import annotations

from ..errors import DataError, FmuError
from ..signals import unit_of
from ..units import conversion
from .container import Dataset

__all__ = ["to_house_units"]


def to_house_units(dataset: Dataset, where: str) -> Dataset:
    """``dataset`` with every known signal in the package's unit (exact powers of ten).

    Raises
    ------
    DataError
        If a known signal declares a unit of another quantity or an unknown unit.
    """
    signals = dict(dataset.signals)
    units = dict(dataset.units)
    changed = False
    for name, declared in dataset.units.items():
        house = unit_of(name)
        if not house or not declared.strip() or declared.strip().lower() == house.lower():
            units[name] = house or declared
            continue
        try:
            conv = conversion(declared, house, variable=f"column `{name}`")
        except FmuError as exc:
            raise DataError(f"{where}: {exc}") from None
        signals[name] = conv.forward(dataset.signals[name])
        units[name] = house
        changed = True
    if not changed:
        return Dataset(dataset.time, dataset.signals, units, dataset.name,
                       dataset.nominal_sample_time)
    return Dataset(dataset.time, signals, units, dataset.name, dataset.nominal_sample_time)
