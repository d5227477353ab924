"""Exact unit conversion between an FMU's variables and the harness units (mm, bar, cm3).

Only conversions by a power of ten are made; each unit is known by its quantity and its decimal
exponent relative to the SI unit, and a value is converted by multiplying or dividing by the
exactly representable ``10.0**k``.  Anything else (another quantity, an unknown unit name) is
refused with a message naming the variable and both units.

========  =====================================================
quantity  units (exponent relative to the SI unit)
========  =====================================================
length    ``m`` (0), ``cm`` (-2), ``mm`` (-3)
pressure  ``Pa`` (0), ``hPa`` (2), ``kPa`` (3), ``MPa`` (6), ``bar`` (5), ``mbar`` (2)
volume    ``m3`` (0), ``l`` / ``dm3`` (-3), ``cm3`` / ``ml`` (-6), ``mm3`` (-9)
========  =====================================================

``m^3`` and ``m³`` spellings are accepted for every volume unit, and so are the spellings of
:data:`ALIASES` (``BAR``, ``KPa``, ``ccm``, ...).  Otherwise a unit's case is part of its name:
``mPa`` (millipascal) is not ``MPa``, and is refused rather than read as it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeVar

from .errors import FmuError

if TYPE_CHECKING:
    import numpy as np

#: A value or an array of values (the same arithmetic element by element).
_V = TypeVar("_V", float, "np.ndarray")

__all__ = ["Conversion", "conversion", "UNITS", "ALIASES", "SAMPLE_TIME", "distinct", "same_unit"]

#: Default sample time (s) of generated data, the controllers, scenarios and exported FMUs:
#: the one default behind every ``sample_time`` argument of the package.
SAMPLE_TIME = 1e-3

#: Unit name -> (quantity, decimal exponent relative to the SI unit).
UNITS: dict[str, tuple[str, int]] = {
    "m": ("length", 0),
    "cm": ("length", -2),
    "mm": ("length", -3),
    "Pa": ("pressure", 0),
    "hPa": ("pressure", 2),
    "mbar": ("pressure", 2),
    "kPa": ("pressure", 3),
    "bar": ("pressure", 5),
    "MPa": ("pressure", 6),
    "m3": ("volume", 0),
    "dm3": ("volume", -3),
    "l": ("volume", -3),
    "L": ("volume", -3),
    "cm3": ("volume", -6),
    "ml": ("volume", -6),
    "mL": ("volume", -6),
    "mm3": ("volume", -9),
}


#: Other spellings of units of :data:`UNITS` that loggers write.  Only spellings that cannot
#: mean another unit: ``MBAR`` (mega- or millibar?) and ``mpa`` are not here.
ALIASES: dict[str, str] = {
    "Bar": "bar", "BAR": "bar", "mBar": "mbar", "pa": "Pa", "PA": "Pa",
    "kpa": "kPa", "KPa": "kPa", "KPA": "kPa", "MPA": "MPa",
    "MM": "mm", "CM3": "cm3", "ccm": "cm3", "cc": "cm3", "MM3": "mm3",
}


def _normalise(unit: str) -> str:
    name = unit.strip().replace("^3", "3").replace("³", "3")
    return ALIASES.get(name, name)


def same_unit(a: str, b: str) -> bool:
    """True if unit names ``a`` and ``b`` are one unit: equal up to the spellings of
    :data:`ALIASES`, ``m^3`` / ``m³`` and surrounding blanks (case counts: ``mV`` is not ``MV``).

    Examples
    --------
    >>> same_unit("BAR", "bar"), same_unit("mPa", "MPa")
    (True, False)
    """
    return _normalise(a) == _normalise(b)


@dataclass(frozen=True)
class Conversion:
    """Multiply (``k >= 0``) or divide (``k < 0``) by ``10.0**|k|``: exact factors only.

    Attributes
    ----------
    source, target : str
        Unit names (as given).
    exponent : int
        ``k`` in ``target_value = source_value * 10**k``.
    """

    source: str
    target: str
    exponent: int = 0

    @property
    def identity(self) -> bool:
        """True if no scaling is needed."""
        return self.exponent == 0

    def forward(self, value: _V) -> _V:
        """``value`` (a float or an array) in :attr:`source` units expressed in :attr:`target`
        units."""
        k = self.exponent
        if k == 0:
            return value
        return value * 10.0**k if k > 0 else value / 10.0**-k

    def backward(self, value: float) -> float:
        """``value`` in :attr:`target` units expressed in :attr:`source` units."""
        k = self.exponent
        if k == 0:
            return value
        return value / 10.0**k if k > 0 else value * 10.0**-k


def conversion(source: str, target: str, *, variable: str) -> Conversion:
    """Exact conversion from unit ``source`` to unit ``target``.

    Parameters
    ----------
    source, target : str
        Unit names; an empty ``source`` (the FMU declares no unit) means ``target``.
    variable : str
        Name used in the error message (e.g. ``"plant variable `p_sys`"``).

    Raises
    ------
    FmuError
        If the units are of different quantities, or either is not in :data:`UNITS`.
    """
    if not source.strip() or same_unit(source, target):
        return Conversion(source or target, target, 0)
    s, t = UNITS.get(_normalise(source)), UNITS.get(_normalise(target))
    if s is None or t is None or s[0] != t[0]:
        raise FmuError(
            f"{variable} has unit `{source}`, which cannot be converted exactly to `{target}` "
            f"(known: {', '.join(UNITS)})"
        )
    return Conversion(source, target, s[1] - t[1])


def distinct(a: float, b: float) -> tuple[str, str]:
    """``a`` and ``b`` printed with the fewest significant digits (6 to 17) that tell them apart,
    for a message saying that they differ (``:g`` prints 1/750 and 0.001333333333 alike).

    Examples
    --------
    >>> distinct(1 / 750, 0.001333333333)
    ('0.0013333333333', '0.001333333333')
    """
    for digits in range(6, 18):
        pa, pb = f"{a:.{digits}g}", f"{b:.{digits}g}"
        if pa != pb:
            return pa, pb
    return f"{a:.17g}", f"{b:.17g}"
