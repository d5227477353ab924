"""The ``[reference]`` table of a scenario file and the demand it gives, checked.

:func:`read_reference` reads the kind and its keys (a parametric kind's numbers, or the samples
of a ``table`` or a ``csv`` file); :func:`check_demand` and :func:`check_demand_ceiling` check
the demand of the whole scenario (0 bar or more, at most :data:`MAX_DEMAND_BAR`).  The file
format is described in :mod:`.scenarios`.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ScenarioError
from .scenario_model import REFERENCE_KINDS, SampledReference, Scenario
from .scenario_values import float_array, toml_table, typed_value

__all__ = ["MAX_DEMAND_BAR", "read_reference", "check_demand", "check_demand_ceiling"]

#: Optional keys (and their defaults) of the sampled kinds.
_SAMPLED_OPTIONAL: dict[str, dict[str, str]] = {
    "table": {"interpolation": "linear"},
    "csv": {"column": "pressure_demand", "interpolation": "linear"},
}
_INTERPOLATIONS = ("linear", "hold")
#: Keys of the parametric kinds that are times within the run.
_TIME_KEYS = ("t_step", "t_start")


def read_reference(doc: Mapping[str, Any], top: Mapping[str, Any], path: Path
                   ) -> tuple[str, dict[str, float], SampledReference | None]:
    """The ``[reference]`` table of scenario document ``doc`` (file ``path``).

    Parameters
    ----------
    doc : mapping
        The whole scenario document.
    top : mapping
        Its checked top-level keys (``duration`` and ``sample_time`` are used).
    path : Path
        The scenario file (messages name it; a ``csv`` file is relative to it).

    Returns
    -------
    kind : str
        The reference kind.
    reference : dict of str to float
        The keys of a parametric kind (empty for ``table`` and ``csv``).
    samples : SampledReference or None
        The samples of a ``table`` or ``csv`` kind.

    Raises
    ------
    ScenarioError
        A missing table or key, an unknown kind or key, a mistyped or inconsistent value.
    """
    where = str(path)
    ref_doc = toml_table(doc, "reference", where, required=True)
    if "kind" not in ref_doc:
        raise ScenarioError(f"{where}: missing key `reference.kind`")
    kind = typed_value(ref_doc, "kind", str, f"{where} [reference]")
    if kind not in REFERENCE_KINDS:
        raise ScenarioError(
            f"{where}: unknown `reference.kind` {kind!r}; known: {', '.join(REFERENCE_KINDS)}"
        )
    needed = REFERENCE_KINDS[kind]
    optional = _SAMPLED_OPTIONAL.get(kind, {})
    extra = sorted(set(ref_doc) - set(needed) - set(optional) - {"kind"})
    if extra:
        raise ScenarioError(f"{where}: unknown key `reference.{extra[0]}` for kind {kind!r}")
    for key in needed:
        if key not in ref_doc:
            raise ScenarioError(f"{where}: missing key `reference.{key}` (kind {kind!r})")
    ref: dict[str, float] = {}
    samples = None
    if optional:
        samples = _sampled_reference(kind, ref_doc, path)
    else:
        for key in needed:
            ref[key] = typed_value(ref_doc, key, float, f"{where} [reference]")
        _check_reference(kind, ref, where)
        _check_frequencies(kind, ref, top["sample_time"], where)
        _check_times(ref, top["duration"], where)
    if samples is not None and not samples.time[0] < top["duration"]:
        raise ScenarioError(
            f"{where}: the demand samples start at {samples.time[0]:g} s, after the end of the "
            f"run (`duration` {top['duration']:g} s)"
        )
    return kind, ref, samples


def _sampled_reference(kind: str, doc: Mapping[str, Any], path: Path) -> SampledReference:
    """The samples of a ``table`` or ``csv`` reference, validated (messages name the key)."""
    where = str(path)
    opts = dict(_SAMPLED_OPTIONAL[kind])
    for key in opts:
        if key in doc:
            opts[key] = typed_value(doc, key, str, f"{where} [reference]")
    if opts["interpolation"] not in _INTERPOLATIONS:
        raise ScenarioError(
            f"{where}: `reference.interpolation` must be one of {', '.join(_INTERPOLATIONS)}, "
            f"got {opts['interpolation']!r}"
        )
    if kind == "table":
        time = float_array(doc, "time", where)
        value = float_array(doc, "value", where)
        if time.size != value.size:
            raise ScenarioError(
                f"{where}: `reference.time` has {time.size} items but `reference.value` has "
                f"{value.size}"
            )
        bad = np.flatnonzero(np.diff(time) <= 0)
        if bad.size:
            k = int(bad[0]) + 1
            raise ScenarioError(
                f"{where}: `reference.time` item {k + 1} ({time[k]:g}) is not after item {k} "
                f"({time[k - 1]:g}); times must be strictly increasing"
            )
        origin = "`reference.time` item 1"
    else:
        time, value, origin = _read_demand_csv(doc, opts["column"], path)
    if time[0] < 0:
        raise ScenarioError(f"{where}: {origin} is {time[0]:g} s; times must start at 0 or later")
    return SampledReference(time, value, opts["interpolation"])


def _read_demand_csv(doc: Mapping[str, Any], column: str, path: Path
                     ) -> tuple[np.ndarray, np.ndarray, str]:
    from ..data.io_csv import check_time_column, parse_csv_header
    from ..data.readers import MANIFEST_NAME, read_manifest, time_in_seconds
    from ..errors import DataError, FmuError
    from ..units import conversion

    where = str(path)
    name = typed_value(doc, "file", str, f"{where} [reference]")
    if not name.strip():
        raise ScenarioError(f"{where}: `reference.file` is empty; name the CSV file (relative "
                            "to the scenario file)")
    csv_path = path.parent / name
    if csv_path.is_dir():
        raise ScenarioError(f"{where}: `reference.file` {csv_path} is a folder, expected a CSV "
                            "file")
    if not csv_path.is_file():
        what = "not found" if not csv_path.exists() else "is not a regular file"
        raise ScenarioError(f"{where}: `reference.file` {csv_path} {what}")
    try:
        # the time and demand columns only: a logger's text or empty status column refuses
        # nothing, as with the data commands
        header, names, values = parse_csv_header(csv_path, require_time=False,
                                                 keep=(column,))
        if not names or names[0] != "time":
            raise ScenarioError(
                f"{where}: `reference.file` {csv_path}: row 1: missing `time` column (s, the "
                f"first column); found: {', '.join(header)}"
            )
        # the units a manifest next to the log declares, as the data commands read them
        mpath = csv_path.parent / MANIFEST_NAME
        units, _ = read_manifest(mpath, required=False)
        time = time_in_seconds(values[:, 0], units.get("time", ""), csv_path, mpath)
        check_time_column(csv_path, time, uniform=False)
    except DataError as exc:
        raise ScenarioError(f"{where}: `reference.file`: {exc}") from None
    if column == names[0]:
        raise ScenarioError(
            f"{where}: `reference.column` `{column}` is the time column of "
            f"{csv_path}; name the demand column")
    if column not in names:
        raise ScenarioError(
            f"{where}: `reference.file` {csv_path}: no column `{column}` (set "
            f"`reference.column`); found: {', '.join(header)}"
        )
    try:
        to_bar = conversion(units.get(column, ""), "bar", variable=f"column `{column}`")
    except FmuError as exc:
        raise ScenarioError(f"{where}: `reference.file` {csv_path}: {exc} ({mpath})") from None
    demand = to_bar.forward(values[:, names.index(column)])
    return time, demand, f"{csv_path} row 2 `time`"


def _check_reference(kind: str, ref: Mapping[str, float], where: str) -> None:
    if kind == "step" and ref["initial"] == ref["final"]:
        raise ScenarioError(f"{where}: `reference.final` equals `reference.initial`")
    if kind == "ramp" and ref["rate"] <= 0:
        raise ScenarioError(f"{where}: `reference.rate` must be positive")
    if kind == "triangle" and ref["frequency"] <= 0:
        raise ScenarioError(f"{where}: `reference.frequency` must be positive")
    if kind == "triangle" and not ref["low"] < ref["high"]:
        raise ScenarioError(f"{where}: `reference.low` ({ref['low']:g} bar) must be below "
                            f"`reference.high` ({ref['high']:g} bar)")
    if kind == "sine_sweep" and (ref["f_start"] <= 0 or ref["f_end"] <= 0):
        raise ScenarioError(f"{where}: `reference.f_start` and `f_end` must be positive")
    if kind == "pedal" and ref["ramp_time"] <= 0:
        raise ScenarioError(f"{where}: `reference.ramp_time` must be positive")
    if kind == "pedal" and not ref["travel"] > 0:
        # a travel of 0 or less maps to a demand of 0 bar throughout: a run that tests nothing
        raise ScenarioError(f"{where}: `reference.travel` ({ref['travel']:g} mm) must be "
                            "positive: the pedal travels from rest (0 mm) into the pedal")


def _check_frequencies(kind: str, ref: Mapping[str, float], sample_time: float,
                       where: str) -> None:
    """Refuse a triangle or sweep above half the sample rate: sampled, it aliases (a triangle
    of 1 MHz sampled at 1 kHz is a constant demand)."""
    keys = {"triangle": ("frequency",), "sine_sweep": ("f_start", "f_end")}.get(kind, ())
    nyquist = 0.5 / sample_time
    for key in keys:
        if not ref[key] < nyquist:
            raise ScenarioError(
                f"{where}: `reference.{key}` {ref[key]:g} Hz is not below half the sample "
                f"rate ({nyquist:g} Hz at `sample_time` {sample_time:g} s): the sampled demand "
                "would alias")


def _check_times(ref: Mapping[str, float], duration: float, where: str) -> None:
    for key in _TIME_KEYS:
        if key in ref and not 0.0 <= ref[key] < duration:
            raise ScenarioError(
                f"{where}: `reference.{key}` ({ref[key]:g} s) must lie in the run, from 0 to "
                f"before `duration` ({duration:g} s)"
            )


#: The keys that set the level of the demand of each reference kind, named when it is out of
#: range.
_LEVEL_KEYS = {"step": ("initial", "final"), "ramp": ("initial", "final"),
               "triangle": ("low", "high"), "sine_sweep": ("mean", "amplitude"),
               "pedal": ("travel",), "table": ("value",), "csv": ("column",)}


def _demand(scenario: Scenario) -> np.ndarray:
    """The scenario's demand at its samples; a level that overflows (a pedal travel of 1e300
    mm) is inf, refused by :func:`check_demand_ceiling`, without numpy's warnings."""
    with np.errstate(over="ignore", invalid="ignore"):
        return scenario.reference_signal()


def _from_keys(scenario: Scenario) -> str:
    """``; check `reference.final`...``: the keys the demand's level comes from."""
    if scenario.kind == "pedal":
        return f"; check `reference.travel` ({scenario.reference['travel']:g} mm)"
    keys = " and ".join(f"`reference.{k}`" for k in _LEVEL_KEYS.get(scenario.kind, ()))
    return f"; check {keys}" if keys else ""


def check_demand(scenario: Scenario, where: str) -> None:
    """Refuse a demand below 0 bar (a gauge pressure the actuator cannot be asked for)."""
    demand = _demand(scenario)
    k = int(np.argmin(demand))
    if demand[k] < 0.0:
        raise ScenarioError(
            f"{where}: the pressure demand is {demand[k]:g} bar at {k * scenario.sample_time:g} "
            f"s; demands are gauge pressures, 0 bar or more{_from_keys(scenario)}"
        )


#: Highest pressure demand a scenario may hold, in bar: fifty times what a car's brakes reach.
#: Beyond it a demand is a typo (``1e300``), and the metrics' arithmetic overflows on it.
MAX_DEMAND_BAR = 10_000.0


def check_demand_ceiling(scenario: Scenario, where: str) -> None:
    """Refuse a demand above :data:`MAX_DEMAND_BAR` (or not finite)."""
    demand = _demand(scenario)
    k = int(np.argmax(np.where(np.isfinite(demand), demand, np.inf)))
    if not demand[k] <= MAX_DEMAND_BAR:
        raise ScenarioError(
            f"{where}: the pressure demand is {demand[k]:g} bar at {k * scenario.sample_time:g} "
            f"s; a demand above {MAX_DEMAND_BAR:g} bar is not a brake pressure"
            f"{_from_keys(scenario)}"
        )
