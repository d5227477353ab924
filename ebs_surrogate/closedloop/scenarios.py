"""Closed-loop scenario files (TOML) turned into reference profiles, options and pass/fail limits.

A scenario file (``ebs_surrogate/closedloop/builtin_scenarios/<name>.toml`` for the shipped
ones; ``sims/scenarios`` links there)::

    description = "0 -> 100 bar demand step"   # optional, default the file name
    duration = 0.6            # s, a whole number of sample times
    sample_time = 0.001       # s, must equal the controller's

    [reference]               # one of the kinds in REFERENCE_KINDS, with its keys
    kind = "step"
    initial = 0.0             # bar
    final = 100.0             # bar
    t_step = 0.05             # s

    [options]                 # all optional
    noise_rms = 0.3           # bar, measurement noise fed to the controller
    delay_samples = 0         # extra measurement delay in controller samples
    eval_start = 0.0          # s, start of the tracking-metric window

    [limits]                  # metric = { max = ..., min = ... }
    t90 = { max = 0.150 }
    overshoot = { max = 5.0 }

Reference kinds (all pressures in bar, times in s, frequencies in Hz; before its start every
profile holds its first value; ``t_step``, ``t_start`` and ``eval_start`` lie in the run, and
every kind but ``csv`` -- a recording may carry sensor noise around 0 -- asks for 0 bar or more,
and no kind for more than :data:`MAX_DEMAND_BAR`):

* ``step``: ``initial``, ``final``, ``t_step``;
* ``ramp``: ``initial``, ``final``, ``rate`` (bar/s), ``t_start``;
* ``triangle``: ``low`` below ``high``, ``frequency``, ``t_start`` (starts at ``low``, rising);
* ``sine_sweep``: ``mean``, ``amplitude``, ``f_start``, ``f_end``, ``t_start`` (logarithmic
  chirp to the end of the run);
* ``pedal``: ``travel``, ``t_start``, ``ramp_time`` -- pedal travel 0 → ``travel`` mm
  linearly, mapped to a pressure demand by :func:`brake_demand`;
* ``table``: ``time`` and ``value``, arrays of the same length (at least 2; times strictly
  increasing, from 0 on), optional ``interpolation`` = ``"linear"`` (default) or ``"hold"``
  (each value held until the next time) -- a demand written into the file::

      [reference]
      kind = "table"
      time  = [0.0, 0.05, 0.10, 0.40]
      value = [0.0, 0.0,  80.0, 80.0]

* ``csv``: ``file`` (a CSV file, path relative to the TOML file: header row, first column
  ``time`` in s, strictly increasing, any spacing), optional ``column`` (the demand column in
  bar, default ``pressure_demand``) and ``interpolation`` -- replays a recorded demand.  A
  ``manifest.json`` next to the file is read as the data commands read it: a unit it declares
  for the column (``MPa``, ``kPa``) or for ``time`` (``ms``) is converted exactly.

``table`` and ``csv`` hold the last value after their last time stamp.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ScenarioError
from ..fileio import huge_integer, read_toml, toml_float
from .metrics import STEP_METRICS, TRACKING_METRICS
from .scenario_model import (
    REFERENCE_KINDS,
    Limit,
    SampledReference,
    Scenario,
    check_sample_time,
    whole_samples,
)

__all__ = ["load_scenario", "known_scenarios", "scenario_dir"]

#: Optional keys (and their defaults) of the sampled kinds.
_SAMPLED_OPTIONAL: dict[str, dict[str, str]] = {
    "table": {"interpolation": "linear"},
    "csv": {"column": "pressure_demand", "interpolation": "linear"},
}
_INTERPOLATIONS = ("linear", "hold")
_OPTIONS: dict[str, type] = {"noise_rms": float, "delay_samples": int, "eval_start": float}
_TOP: dict[str, type] = {"description": str, "duration": float, "sample_time": float}
#: Top-level keys that may be left out (``description`` then is the file name).
_TOP_OPTIONAL = ("description",)
#: Keys of the parametric kinds that are times within the run.
_TIME_KEYS = ("t_step", "t_start")



def scenario_dir() -> Path:
    """Directory of the scenario files shipped with the package."""
    return Path(str(resources.files("ebs_surrogate.closedloop") / "builtin_scenarios"))


def known_scenarios() -> list[str]:
    """Names of the shipped scenarios, sorted."""
    return sorted(p.stem for p in scenario_dir().glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Read and validate a scenario by shipped name or by file path.

    Parameters
    ----------
    name_or_path : str or Path
        A shipped scenario name (``"step_100bar"``) or a path to a ``.toml`` file.

    Raises
    ------
    ScenarioError
        Unknown name (the message lists the known ones), unreadable or malformed file (file and
        line), a missing, unknown or mistyped key (named), or an inconsistent value.
    """
    text = str(name_or_path)
    if not text.strip():
        raise ScenarioError("scenario: empty name; give a shipped scenario's name or a .toml "
                            f"file (known: {', '.join(known_scenarios())})")
    looks_like_path = isinstance(name_or_path, Path) or text.endswith(".toml") or "/" in text
    if looks_like_path:
        path = Path(name_or_path)
        if path.is_dir():
            raise ScenarioError(
                f"scenario file {path} is a folder, expected a .toml file (`ebs-surrogate test "
                f"--suite {path}` runs every scenario in a folder)")
        if not path.is_file():
            raise ScenarioError(f"scenario file {path} not found")
    elif Path(text).is_dir():
        raise ScenarioError(
            f"`{text}` is a directory; a scenario is one .toml file (`ebs-surrogate test "
            f"--suite {text}` runs every scenario in a directory)"
        )
    else:
        path = scenario_dir() / f"{text}.toml"
        if not path.is_file():
            raise ScenarioError(
                f"unknown scenario `{text}`; known: {', '.join(known_scenarios())}"
            )
    return _parse(read_toml(path, str(path), ScenarioError), path)


def _typed(doc: Mapping[str, Any], key: str, typ: type, where: str) -> Any:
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


def _table(doc: Mapping[str, Any], key: str, where: str, *, required: bool) -> dict[str, Any]:
    if key not in doc:
        if required:
            raise ScenarioError(f"{where}: missing table `[{key}]`")
        return {}
    value = doc[key]
    if not isinstance(value, dict):
        raise ScenarioError(f"{where}: `{key}` must be a table, got {type(value).__name__}")
    return value


def _parse(doc: dict[str, Any], path: Path) -> Scenario:
    where = str(path)
    allowed = set(_TOP) | {"reference", "options", "limits"}
    unknown = sorted(set(doc) - allowed)
    if unknown:
        raise ScenarioError(f"{where}: unknown key `{unknown[0]}`; allowed: {sorted(allowed)}")
    top: dict[str, Any] = {}
    for key, typ in _TOP.items():
        if key in doc:
            top[key] = _typed(doc, key, typ, where)
        elif key not in _TOP_OPTIONAL:
            raise ScenarioError(f"{where}: missing key `{key}`")
    top.setdefault("description", path.stem)
    if top["duration"] <= 0 or top["sample_time"] <= 0:
        raise ScenarioError(f"{where}: `duration` and `sample_time` must be positive")
    if top["sample_time"] > top["duration"]:
        raise ScenarioError(f"{where}: `sample_time` exceeds `duration`")
    check_sample_time(top["sample_time"], f"{where}: `sample_time`")
    samples_f = top["duration"] / top["sample_time"]
    if not whole_samples(top["duration"], top["sample_time"]):
        raise ScenarioError(
            f"{where}: `duration` ({top['duration']:g} s) is not a whole number of sample "
            f"times ({top['sample_time']:g} s): {samples_f:.6g} samples"
        )

    ref_doc = _table(doc, "reference", where, required=True)
    if "kind" not in ref_doc:
        raise ScenarioError(f"{where}: missing key `reference.kind`")
    kind = _typed(ref_doc, "kind", str, f"{where} [reference]")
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
            ref[key] = _typed(ref_doc, key, float, f"{where} [reference]")
        _check_reference(kind, ref, where)
        _check_frequencies(kind, ref, top["sample_time"], where)
        _check_times(ref, top["duration"], where)
    if samples is not None and not samples.time[0] < top["duration"]:
        raise ScenarioError(
            f"{where}: the demand samples start at {samples.time[0]:g} s, after the end of the "
            f"run (`duration` {top['duration']:g} s)"
        )

    opt_doc = _table(doc, "options", where, required=False)
    extra = sorted(set(opt_doc) - set(_OPTIONS))
    if extra:
        raise ScenarioError(f"{where}: unknown key `options.{extra[0]}`; allowed: {list(_OPTIONS)}")
    opts = {k: _typed(opt_doc, k, t, f"{where} [options]") for k, t in _OPTIONS.items()
            if k in opt_doc}
    if opts.get("noise_rms", 0.0) < 0 or opts.get("delay_samples", 0) < 0:
        raise ScenarioError(
            f"{where}: `options.noise_rms` and `options.delay_samples` must be >= 0"
        )
    if not opts.get("noise_rms", 0.0) <= MAX_DEMAND_BAR:
        raise ScenarioError(
            f"{where}: `options.noise_rms` {opts['noise_rms']:g} bar is above "
            f"{MAX_DEMAND_BAR:g} bar; the measurement noise of a pressure sensor is a few bar"
        )

    eval_start = float(opts.get("eval_start", 0.0))
    if not 0.0 <= eval_start < top["duration"]:
        raise ScenarioError(
            f"{where}: `options.eval_start` ({eval_start:g} s) must lie in the run, from 0 to "
            f"before `duration` ({top['duration']:g} s)"
        )

    limits = _parse_limits(_table(doc, "limits", where, required=False), kind, where)
    scenario = Scenario(
        name=path.stem,
        description=top["description"],
        duration=top["duration"],
        sample_time=top["sample_time"],
        kind=kind,
        reference=ref,
        noise_rms=float(opts.get("noise_rms", 0.0)),
        delay_samples=int(opts.get("delay_samples", 0)),
        eval_start=eval_start,
        limits=limits,
        source=path,
        samples=samples,
    )
    scenario.check_length()  # and that `eval_start` leaves samples to score
    if kind != "csv":  # a recorded demand may carry sensor noise around 0 bar
        _check_demand(scenario, where)
    _check_demand_ceiling(scenario, where)
    return scenario


def _float_array(doc: Mapping[str, Any], key: str, where: str) -> np.ndarray:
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


def _sampled_reference(kind: str, doc: Mapping[str, Any], path: Path) -> SampledReference:
    """The samples of a ``table`` or ``csv`` reference, validated (messages name the key)."""
    where = str(path)
    opts = dict(_SAMPLED_OPTIONAL[kind])
    for key in opts:
        if key in doc:
            opts[key] = _typed(doc, key, str, f"{where} [reference]")
    if opts["interpolation"] not in _INTERPOLATIONS:
        raise ScenarioError(
            f"{where}: `reference.interpolation` must be one of {', '.join(_INTERPOLATIONS)}, "
            f"got {opts['interpolation']!r}"
        )
    if kind == "table":
        time = _float_array(doc, "time", where)
        value = _float_array(doc, "value", where)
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
    from ..data.io_csv import check_time_column, parse_csv
    from ..data.readers import MANIFEST_NAME, read_manifest, time_in_seconds
    from ..errors import DataError, FmuError
    from ..units import conversion

    where = str(path)
    name = _typed(doc, "file", str, f"{where} [reference]")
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
        names, values = parse_csv(csv_path, require_time=False)
        if names[0] != "time":
            raise ScenarioError(
                f"{where}: `reference.file` {csv_path}: row 1: missing `time` column (s, the "
                f"first column); found: {', '.join(names)}"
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
            f"`reference.column`); found: {', '.join(names)}"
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
    mm) is inf, refused by :func:`_check_demand_ceiling`, without numpy's warnings."""
    with np.errstate(over="ignore", invalid="ignore"):
        return scenario.reference_signal()


def _from_keys(scenario: Scenario) -> str:
    """``; check `reference.final`...``: the keys the demand's level comes from."""
    if scenario.kind == "pedal":
        return f"; check `reference.travel` ({scenario.reference['travel']:g} mm)"
    keys = " and ".join(f"`reference.{k}`" for k in _LEVEL_KEYS.get(scenario.kind, ()))
    return f"; check {keys}" if keys else ""


def _check_demand(scenario: Scenario, where: str) -> None:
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


def _check_demand_ceiling(scenario: Scenario, where: str) -> None:
    """Refuse a demand above :data:`MAX_DEMAND_BAR` (or not finite)."""
    demand = _demand(scenario)
    k = int(np.argmax(np.where(np.isfinite(demand), demand, np.inf)))
    if not demand[k] <= MAX_DEMAND_BAR:
        raise ScenarioError(
            f"{where}: the pressure demand is {demand[k]:g} bar at {k * scenario.sample_time:g} "
            f"s; a demand above {MAX_DEMAND_BAR:g} bar is not a brake pressure"
            f"{_from_keys(scenario)}"
        )


def _parse_limits(doc: Mapping[str, Any], kind: str, where: str) -> tuple[Limit, ...]:
    allowed = dict(TRACKING_METRICS)
    if kind == "step":
        allowed.update(STEP_METRICS)
    out = []
    for metric, band in doc.items():
        if metric not in allowed:
            raise ScenarioError(
                f"{where}: unknown limit metric `{metric}` for kind {kind!r}; "
                f"known: {', '.join(sorted(allowed))}"
            )
        if not isinstance(band, dict) or not band or set(band) - {"min", "max"}:
            raise ScenarioError(
                f"{where}: `limits.{metric}` must be a table with `min` and/or `max`"
            )
        lo = _typed(band, "min", float, f"{where} [limits.{metric}]") if "min" in band else None
        hi = _typed(band, "max", float, f"{where} [limits.{metric}]") if "max" in band else None
        if lo is not None and hi is not None and lo > hi:
            raise ScenarioError(
                f"{where}: `limits.{metric}` has `min` {lo:g} above `max` {hi:g}; no value "
                "could pass"
            )
        out.append(Limit(metric, lo, hi))
    return tuple(out)
