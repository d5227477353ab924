"""Typed values of a scenario file's TOML: numbers, texts, tables and number arrays, checked.

Each function returns the value under a key in the form a scenario keeps (a finite float, an
int, a str, a table, an array) or raises :class:`~ebs_surrogate.errors.ScenarioError` naming
the file and the key.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..errors import ScenarioError
from ..fileio import huge_integer, toml_float

__all__ = ["typed_value", "toml_table", "float_array"]


def typed_value(doc: Mapping[str, Any], key: str, typ: type, where: str) -> Any:
    """``doc[key]`` checked to be a ``typ`` (for ``float`` a finite int or float, returned as a
    float; for ``int`` an int; never a bool), else :class:`~ebs_surrogate.errors.ScenarioError`
    naming ``where`` and ``key``."""
    value = doc[key]
    if typ is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        number = toml_float(value) if ok else None
        if ok and number is None:
            raise ScenarioError(f"{where}: `{key}` must be finite, got {huge_integer(value)}")
        if number is not None and not math.isfinite(number):
            raise ScenarioError(f"{where}: `{key}` must be finite, got {value}")
        value = number if ok else value
    elif typ is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = isinstance(value, typ)
    if not ok:
        raise ScenarioError(
            f"{where}: `{key}` must be {typ.__name__}, got {type(value).__name__} {value!r}"
        )
    return value


def toml_table(doc: Mapping[str, Any], key: str, where: str, *, required: bool) -> dict[str, Any]:
    """The table ``doc[key]`` (empty if absent and not ``required``), else
    :class:`~ebs_surrogate.errors.ScenarioError`."""
    if key not in doc:
        if required:
            raise ScenarioError(f"{where}: missing table `[{key}]`")
        return {}
    value = doc[key]
    if not isinstance(value, dict):
        raise ScenarioError(f"{where}: `{key}` must be a table, got {type(value).__name__}")
    return value


def float_array(doc: Mapping[str, Any], key: str, where: str) -> np.ndarray:
    """``doc[key]``, an array of at least 2 finite numbers, as a float array."""
    value = doc[key]
    if not isinstance(value, list) or len(value) < 2:
        raise ScenarioError(f"{where}: `reference.{key}` must be an array of at least 2 numbers")
    for i, v in enumerate(value):
        number = None if isinstance(v, bool) or not isinstance(v, int | float) else toml_float(v)
        if number is None or not math.isfinite(number):
            got = huge_integer(v) if isinstance(v, int) and number is None else repr(v)
            raise ScenarioError(
                f"{where}: `reference.{key}` item {i + 1} must be a finite number, got {got}"
            )
    return np.asarray(value, dtype=float)
