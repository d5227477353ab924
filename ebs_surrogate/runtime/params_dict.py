"""CANFIS parameters as a JSON-able dict and back, checked (the ``canfis`` and ``arx`` fields).

Numpy and the standard library only: FMUs ship this file.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import canfis
from .doc_fields import json_float_list

__all__ = ["MAX_FILE_RULES", "params_to_dict", "params_from_dict"]


def params_to_dict(params: canfis.CanfisParams) -> dict[str, Any]:
    """JSON-able dict of plain Python lists/floats; inverse of :func:`params_from_dict`."""
    return {
        "n_mfs": list(params.n_mfs),
        "centers": [[float(v) for v in c] for c in params.centers],
        "log_widths": [[float(v) for v in s] for s in params.log_widths],
        "consequents": params.consequents.tolist(),
    }


def params_from_dict(data: Any, where: str = "canfis") -> canfis.CanfisParams:
    """Build and validate :class:`~.canfis.CanfisParams` from :func:`params_to_dict` output.

    Parameters
    ----------
    data : dict
        ``{"n_mfs", "centers", "log_widths", "consequents"}``.
    where : str
        Name of the parameters in messages (``canfis`` or ``arx``).

    Raises
    ------
    ValueError
        On missing or unknown keys, wrong types or inconsistent shapes; the message names the
        field (e.g. ``canfis.log_widths[0][1]``).
    """
    if not isinstance(data, dict):
        raise ValueError(f"`{where}`: CANFIS parameters must be a dict, got "
                         f"{type(data).__name__}")
    keys = ("n_mfs", "centers", "log_widths", "consequents")
    missing = [k for k in keys if k not in data]
    if missing:
        raise ValueError(f"`{where}`: CANFIS parameters miss keys {missing}; found "
                         f"{sorted(data)}")
    extra = sorted(set(data) - set(keys))
    if extra:
        raise ValueError(f"`{where}`: CANFIS parameters have unknown keys {extra}")
    n_mfs = data["n_mfs"]
    if not isinstance(n_mfs, list) or not n_mfs or not all(
        isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in n_mfs
    ):
        raise ValueError(f"`{where}.n_mfs` must be a non-empty list of integers >= 1, got "
                         f"{n_mfs!r}")
    seqs = {}
    for name in ("centers", "log_widths"):
        seq = data[name]
        if not isinstance(seq, list) or len(seq) != len(n_mfs):
            raise ValueError(f"`{where}.{name}` must be a list of {len(n_mfs)} lists (one per "
                             f"input), got {_shape_text(seq)}")
        seqs[name] = tuple(np.array(json_float_list(f"{where}.{name}[{i}]", c, n))
                           for i, (c, n) in enumerate(zip(seq, n_mfs, strict=True)))
    n_rules = math.prod(n_mfs)
    if n_rules > MAX_FILE_RULES:
        raise ValueError(f"`{where}.n_mfs` gives {n_rules} rules; a model file has at most "
                         f"{MAX_FILE_RULES}")
    flag = _first_bool(data["consequents"])
    if flag is not None:  # numpy would read true as 1
        raise ValueError(f"`{where}.consequents{flag}` must be a number, got a boolean")
    try:
        raw = np.array(data["consequents"])
    except (TypeError, ValueError):
        raise ValueError(f"`{where}.consequents` must be a nested list of shape "
                         f"({n_rules}, {len(n_mfs) + 1}, n_outputs) of numbers") from None
    if raw.dtype.kind not in "if":
        raise ValueError(f"`{where}.consequents` must contain only numbers, got dtype "
                         f"{raw.dtype}")
    try:
        return canfis.CanfisParams(tuple(n_mfs), seqs["centers"], seqs["log_widths"],
                                   raw.astype(np.float64))
    except ValueError as exc:
        raise ValueError(f"`{where}`: {exc}") from None


#: Largest number of rules a model file may have (training allows at most 4096).
MAX_FILE_RULES = 4096


def _first_bool(value: Any) -> str | None:
    """The index (``[3][1][0]``) of the first boolean in nested lists ``value``, or None."""
    stack: list[tuple[str, Any]] = [("", value)]
    while stack:
        where, node = stack.pop()
        if isinstance(node, bool):
            return where
        if isinstance(node, list):
            stack.extend(reversed([(f"{where}[{k}]", v) for k, v in enumerate(node)]))
    return None


def _shape_text(seq: Any) -> str:
    return f"{len(seq)} entries" if isinstance(seq, list) else type(seq).__name__
