"""Boost controllers described by a TOML file, built like the nominal one with python-control.

A controller file::

    name = "my_pi"                 # optional (default: the file stem)
    sample_time = 0.001            # s, optional (default: the scenario's)

    [pid]                          # required
    kp = 0.0261                    # mm/bar
    ki = 2.09                      # mm/(bar s)
    kd = 0.0                       # mm s/bar (optional, default 0)
    derivative_filter = 0.002      # s, time constant of the D term's filter (needed if kd > 0)

    [feedforward]                  # optional: plunger position for the (shaped) reference
    pressure = [0.0, 10.0, 50.0, 100.0, 200.0]     # bar, strictly increasing
    volume = [0.0, 2.31, 3.91, 5.56, 7.28]         # cm3 the plunger displaces at that pressure
    piston_area = 3.801            # cm2: position = 10 volume / area (mm), linear in between

    [prefilter]                    # optional: critically damped 1/(tau s + 1)^2 (ZOH)
    tau = 0.010                    # s (0 disables)

    [rate_limit]                   # optional
    reference = 3000.0             # bar/s
    command = 2000.0               # mm/s (counts as a saturation for the anti-windup)

    [saturation]                   # optional: command clamp
    min = 0.0                      # mm
    max = 40.0                     # mm

    [anti_windup]                  # optional; conditional integration is always on at the clamp
    integration_window = 10.0      # bar: no integration while |e| exceeds it

The continuous PID ``kp + ki/s + kd s/(derivative_filter s + 1)`` is discretised with
``control.c2d(..., "tustin")`` and run by :class:`~.controllers.BoostController`,
the same code as the nominal controller; outside the table the feed-forward holds its end values.

A controller file may instead name a controller FMU (``fmu = "ctrl.fmu"``, relative to the file)
with an optional ``[map]`` table ``ref``, ``measured``, ``command``
(:func:`ebs_surrogate.closedloop.controller_io.open_controller` handles that form).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import control
import numpy as np

from ..errors import ScenarioError
from ..fileio import huge_integer, read_toml, toml_float
from .control_design import PIDesign
from .controllers import BoostController
from .scenario_model import check_sample_time

__all__ = ["PIDDesign", "TableFeedforward", "read_controller_file", "build_controller"]

_SECTIONS: dict[str, dict[str, bool]] = {  # table -> key -> required
    "pid": {"kp": True, "ki": True, "kd": False, "derivative_filter": False},
    "feedforward": {"pressure": True, "volume": True, "piston_area": True},
    "prefilter": {"tau": True},
    "rate_limit": {"reference": False, "command": False},
    "saturation": {"min": False, "max": False},
    "anti_windup": {"integration_window": False},
}
_TOP = {"name", "sample_time", "fmu", "map", *_SECTIONS}


@dataclass(frozen=True)
class PIDDesign(PIDesign):
    """PI gains plus a filtered derivative ``kd s / (tau_d s + 1)`` (mm s/bar, s)."""

    kd: float = 0.0
    tau_d: float = 0.0

    def transfer_function(self) -> control.TransferFunction:
        """Continuous controller ``K_p + K_i/s + K_d s/(tau_d s + 1)`` (mm per bar)."""
        tf = super().transfer_function()
        if self.kd != 0.0:
            tf = tf + control.tf([self.kd, 0.0], [self.tau_d, 1.0])
        return tf


@dataclass(frozen=True)
class TableFeedforward:
    """Plunger position ``10 V(p) / A`` (mm) from a pressure (bar) – volume (cm3) table."""

    pressure: tuple[float, ...]
    volume: tuple[float, ...]
    piston_area: float

    def plunger_position(self, p_bar: float) -> float:
        """Linear interpolation in the table, end values held outside it."""
        return 10.0 * float(np.interp(p_bar, self.pressure, self.volume)) / self.piston_area


def _number(table: Mapping[str, Any], key: str, where: str, *, positive: bool = False,
            finite: bool = False) -> float:
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or (
            toml_float(value) is not None and math.isnan(value)):
        raise ScenarioError(f"{where}: `{key}` must be a number, got {value!r}")
    if toml_float(value) is None:
        raise ScenarioError(f"{where}: `{key}` must be a number in a float's range, got "
                            f"{huge_integer(int(value))}")
    if finite and not math.isfinite(value):
        raise ScenarioError(f"{where}: `{key}` must be finite, got {value!r}")
    if positive and not value > 0:
        raise ScenarioError(f"{where}: `{key}` must be positive, got {value!r}")
    return float(value)


#: Shortest filter time constant, in sample times: a far shorter one is no filter at the
#: sample rate, and discretising it fails (``tau**2`` underflows) or warns of an ill-conditioned
#: matrix.
MIN_TIME_CONSTANT_SAMPLES = 1e-6
#: Longest filter time constant (s), as the longest sample time of a model file: a prefilter of
#: 1e9 s never lets the demand through, and scipy warns of its coefficients.
MAX_TIME_CONSTANT = 1e6


def _check_time_constant(tau: float, dt: float, what: str) -> None:
    if not tau >= MIN_TIME_CONSTANT_SAMPLES * dt:
        raise ScenarioError(f"{what} ({tau:g} s) is below {MIN_TIME_CONSTANT_SAMPLES:g} of the "
                            f"sample time ({dt:g} s): no filter at that sample rate")
    if not tau <= MAX_TIME_CONSTANT:
        raise ScenarioError(f"{what} ({tau:g} s) is above {MAX_TIME_CONSTANT:g} s: a filter "
                            "that slow never passes the demand in a run")


def _vector(table: Mapping[str, Any], key: str, where: str) -> tuple[float, ...]:
    value = table[key]
    if not isinstance(value, list) or len(value) < 2:
        raise ScenarioError(f"{where}: `{key}` must be a list of at least 2 numbers")
    nums = tuple(_number({key: v}, key, where) for v in value)
    if not all(math.isfinite(v) for v in nums):
        raise ScenarioError(f"{where}: `{key}` must hold finite numbers")
    return nums


def read_controller_file(path: str | Path) -> dict[str, Any]:
    """Read and check the structure of a controller file (unknown or missing keys are named).

    Returns
    -------
    dict
        The TOML document.

    Raises
    ------
    ScenarioError
        Unreadable or malformed file, unknown table or key, a missing required key.
    """
    p = Path(path)
    if p.is_dir():
        raise ScenarioError(f"controller file {p} is a folder, expected a .toml file")
    if not p.is_file():
        raise ScenarioError(f"controller file {p} not found" if not p.exists() else
                            f"controller file {p} is not a regular file")
    where = f"controller file {p}"
    doc = read_toml(p, where, ScenarioError)
    unknown = sorted(set(doc) - _TOP)
    if unknown:
        raise ScenarioError(f"{where}: unknown key `{unknown[0]}`; allowed: "
                            f"{', '.join(sorted(_TOP))}")
    if "fmu" in doc:
        other = sorted(set(doc) - {"fmu", "map", "name"})
        if other:
            raise ScenarioError(f"{where}: `{other[0]}` cannot be combined with `fmu`")
        if not isinstance(doc["fmu"], str) or not doc["fmu"]:
            raise ScenarioError(f"{where}: `fmu` must be a file name")
        if not isinstance(doc.get("map", {}), dict):
            raise ScenarioError(f"{where}: `map` must be a table")
        return doc
    if "map" in doc:
        raise ScenarioError(f"{where}: `map` only applies to a controller FMU (`fmu = ...`)")
    if "pid" not in doc:
        raise ScenarioError(f"{where}: missing table `[pid]`")
    for section, keys in _SECTIONS.items():
        if section not in doc:
            continue
        table = doc[section]
        if not isinstance(table, dict):
            raise ScenarioError(f"{where}: `{section}` must be a table")
        extra = sorted(set(table) - set(keys))
        if extra:
            raise ScenarioError(f"{where}: unknown key `{section}.{extra[0]}`; allowed: "
                                f"{', '.join(keys)}")
        for key, required in keys.items():
            if required and key not in table:
                raise ScenarioError(f"{where}: missing key `{section}.{key}`")
    return doc


def build_controller(doc: Mapping[str, Any], *, sample_time: float, where: str,
                     default_name: str = "controller") -> BoostController:
    """Build the :class:`BoostController` a checked controller document describes.

    Parameters
    ----------
    doc : mapping
        From :func:`read_controller_file`.
    sample_time : float
        Used when the document has no ``sample_time``.
    where : str
        Prefix of error messages (the file).
    default_name : str
        Name when the document has none.

    Raises
    ------
    ScenarioError
        A value of the wrong type or out of range (named with its table and key).
    """
    pid = doc["pid"]
    w = f"{where} [pid]"
    kp, ki = _number(pid, "kp", w, finite=True), _number(pid, "ki", w, finite=True)
    kd = _number(pid, "kd", w, finite=True) if "kd" in pid else 0.0
    tau_d = 0.0
    if kd != 0.0:
        if "derivative_filter" not in pid:
            raise ScenarioError(f"{w}: `kd` needs `derivative_filter` (s)")
        tau_d = _number(pid, "derivative_filter", w, positive=True, finite=True)
    if min(kp, ki) < 0 or kd < 0 or kp == ki == 0.0:
        raise ScenarioError(f"{w}: gains must be >= 0 and `kp` or `ki` non-zero")
    dt = (_number(doc, "sample_time", where, positive=True, finite=True)
          if "sample_time" in doc else float(sample_time))
    check_sample_time(dt, f"{where}: `sample_time`")
    if kd != 0.0:
        _check_time_constant(tau_d, dt, f"{w}: `derivative_filter`")
    kwargs: dict[str, Any] = {"feedforward": False, "rate_limit": math.inf,
                              "u_min": -math.inf, "u_max": math.inf,
                              "integration_window": math.inf, "prefilter_tau": 0.0}
    if "feedforward" in doc:
        ff, w = doc["feedforward"], f"{where} [feedforward]"
        pressure, volume = _vector(ff, "pressure", w), _vector(ff, "volume", w)
        if len(pressure) != len(volume):
            raise ScenarioError(f"{w}: `pressure` and `volume` differ in length")
        if any(b <= a for a, b in zip(pressure, pressure[1:], strict=False)):
            raise ScenarioError(f"{w}: `pressure` must be strictly increasing")
        area = _number(ff, "piston_area", w, positive=True, finite=True)
        kwargs["feedforward"] = True
        kwargs["hydraulics"] = TableFeedforward(pressure, volume, area)
    if "prefilter" in doc:
        tau = _number(doc["prefilter"], "tau", f"{where} [prefilter]", finite=True)
        if tau < 0:
            raise ScenarioError(f"{where} [prefilter]: `tau` must be >= 0")
        if tau > 0:
            _check_time_constant(tau, dt, f"{where} [prefilter]: `tau`")
        kwargs["prefilter_tau"] = tau
    rl = doc.get("rate_limit", {})
    for key, arg in (("reference", "rate_limit"), ("command", "command_rate_limit")):
        if key in rl:
            kwargs[arg] = _number(rl, key, f"{where} [rate_limit]", positive=True)
    sat = doc.get("saturation", {})
    for key, arg in (("min", "u_min"), ("max", "u_max")):
        if key in sat:
            kwargs[arg] = _number(sat, key, f"{where} [saturation]")
    if not kwargs["u_max"] > kwargs["u_min"]:
        raise ScenarioError(f"{where} [saturation]: `max` must exceed `min`")
    aw = doc.get("anti_windup", {})
    if "integration_window" in aw:
        kwargs["integration_window"] = _number(aw, "integration_window",
                                               f"{where} [anti_windup]", positive=True)
    name = doc.get("name", default_name)
    if not isinstance(name, str) or not name:
        raise ScenarioError(f"{where}: `name` must be a non-empty string")
    try:
        return BoostController(PIDDesign(kp, ki, kd=kd, tau_d=tau_d), sample_time=dt, name=name,
                               **kwargs)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:  # c2d of extreme values
        raise ScenarioError(f"{where}: cannot discretise the controller at sample time "
                            f"{dt:g} s: {exc}") from None
