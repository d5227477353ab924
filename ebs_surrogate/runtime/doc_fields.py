"""Checks of single fields of a model document: JSON numbers, texts, lists, objects, ranges.

Each check returns the value it is given in the form the model keeps (a float, a list, an
array) or raises ``ValueError`` naming the field; none of them knows the layout of the document
(:mod:`.document`) or the model (:mod:`.model`).  Numpy and the standard library only: FMUs
ship this file.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .structure import text_fault

__all__ = ["NAME_CHARS", "check_model_name", "json_number", "json_text", "json_text_list",
           "json_object", "json_range_pair", "json_float_list", "limit_list", "nonfinite_text",
           "metrics_field", "provenance_field"]


def json_number(name: str, value: Any) -> float:
    """A finite JSON number (not a bool, not a string) as a float."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"`{name}` must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"`{name}` must be a finite number, got {value!r}")
    return float(value)


def json_text(name: str, value: Any, *, lines: bool = False) -> str:
    """``value`` if it is a string that an FMU's model description (XML 1.0) and UTF-8 can hold:
    no control characters (tab and line breaks allowed with ``lines``), no lone surrogates
    (:func:`~.structure.text_fault`)."""
    if not isinstance(value, str):
        raise ValueError(f"`{name}` must be a string, got {value!r}")
    fault = text_fault(value, lines=lines)
    if fault is not None:
        raise ValueError(f"`{name}` contains {fault}")
    return value


#: Longest model name: it becomes the FMU's model name, and (shortened to
#: ``fmu.common.IDENTIFIER_CHARS``) its identifier and binary file name.
NAME_CHARS = 200


def check_model_name(value: str) -> str:
    """``value`` if it can name a model (at most :data:`NAME_CHARS` characters, none of them a
    control character or one that UTF-8 or XML 1.0 cannot hold, which no FMU model description
    can hold), else ``ValueError``."""
    if len(value) > NAME_CHARS:
        raise ValueError(f"the model name has {len(value)} characters, more than {NAME_CHARS}")
    fault = text_fault(value)
    if fault is not None:
        raise ValueError(f"the model name contains {fault}")
    return value


def metrics_field(value: Any) -> dict[str, Any]:
    """``metrics`` as a dict, with the fields the tool reads back checked: ``model_verdicts``
    and ``verdicts`` lists of text, ``closed_loop_check`` an object whose ``verdicts`` is one
    (``evaluate`` prints them).  The rest is free-form."""
    metrics = dict(json_object("metrics", value))
    for key in ("model_verdicts", "verdicts"):
        if key in metrics:
            json_text_list(f"metrics.{key}", metrics[key])
    if "closed_loop_check" in metrics:
        check = json_object("metrics.closed_loop_check", metrics["closed_loop_check"])
        if "verdicts" in check:
            json_text_list("metrics.closed_loop_check.verdicts", check["verdicts"])
    return metrics


def json_text_list(name: str, value: Any) -> list[str]:
    """A JSON list of strings (:func:`json_text`, line breaks allowed)."""
    if not isinstance(value, list):
        shown = "null" if value is None else type(value).__name__
        raise ValueError(f"`{name}` must be a list of strings, got {shown}")
    return [json_text(f"{name}[{k}]", v, lines=True) for k, v in enumerate(value)]


def provenance_field(value: Any) -> dict[str, Any]:
    """``provenance`` as a dict; its ``package_version``, the FMU's ``version`` attribute, is
    text (:func:`json_text`)."""
    prov = dict(json_object("provenance", value))
    if "package_version" in prov:
        json_text("provenance.package_version", prov["package_version"])
    return prov


def json_object(name: str, value: Any) -> dict[str, Any]:
    """``value`` if it is a JSON object (a dict), else ``ValueError`` naming ``name``."""
    if not isinstance(value, dict):
        shown = "null" if value is None else type(value).__name__
        raise ValueError(f"`{name}` must be a JSON object, got {shown}")
    return value


def json_range_pair(name: str, value: Any, size: int) -> tuple[np.ndarray, np.ndarray]:
    """``{"lower": [...], "upper": [...]}`` of ``size`` finite numbers each, lower <= upper."""
    if not isinstance(value, dict) or set(value) != {"lower", "upper"}:
        raise ValueError(f"`{name}` must be a JSON object with exactly `lower` and `upper`")
    lo = np.array(json_float_list(f"{name}.lower", value["lower"], size))
    hi = np.array(json_float_list(f"{name}.upper", value["upper"], size))
    bad = np.flatnonzero(lo > hi)
    if bad.size:
        raise ValueError(f"`{name}`: `lower[{bad[0]}]` exceeds `upper[{bad[0]}]`")
    return lo, hi


def nonfinite_text(arr: np.ndarray) -> str:
    """`` with NaN or inf`` if ``arr`` has a non-finite value, else nothing."""
    return "" if np.all(np.isfinite(arr)) else " with NaN or inf"


def limit_list(name: str, value: Any, none: float) -> np.ndarray:
    """A list of numbers or nulls (no limit: ``none``) as an array."""
    if not isinstance(value, list):
        raise ValueError(f"`{name}` must be a list of numbers or nulls")
    return np.array(json_float_list(name, [none if v is None else v for v in value],
                                finite=False))


def json_float_list(name: str, value: Any, size: int | None = None, *,
                finite: bool = True) -> list[float]:
    """A JSON list of numbers (of length ``size`` if given; finite if ``finite``)."""
    if not isinstance(value, list):
        shown = "null" if value is None else type(value).__name__
        raise ValueError(f"`{name}` must be a list of numbers, got {shown}")
    if size is not None and len(value) != size:
        raise ValueError(f"`{name}` has {len(value)} values, expected {size}")
    for k, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, int | float):
            shown = "null" if v is None else type(v).__name__
            raise ValueError(f"`{name}[{k}]` must be a number, got {shown}")
        if finite and not math.isfinite(v):
            raise ValueError(f"`{name}[{k}]` must be a finite number, got {v!r}")
    return [float(v) for v in value]
