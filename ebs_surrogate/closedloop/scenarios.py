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
and no kind for more than :data:`~.scenario_reference.MAX_DEMAND_BAR`):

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

The ``[reference]`` table is read in :mod:`.scenario_reference`, the typed values of every table
in :mod:`.scenario_values`; this module finds a scenario and reads the rest of the file.
"""

from __future__ import annotations

from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from ..errors import ScenarioError
from ..fileio import read_toml
from .metrics import STEP_METRICS, TRACKING_METRICS
from .scenario_model import Limit, Scenario, check_sample_time, whole_samples
from .scenario_reference import (
    MAX_DEMAND_BAR,
    check_demand,
    check_demand_ceiling,
    read_reference,
)
from .scenario_values import toml_table, typed_value

__all__ = ["load_scenario", "known_scenarios", "scenario_dir"]

_OPTIONS: dict[str, type] = {"noise_rms": float, "delay_samples": int, "eval_start": float}
_TOP: dict[str, type] = {"description": str, "duration": float, "sample_time": float}
#: Top-level keys that may be left out (``description`` then is the file name).
_TOP_OPTIONAL = ("description",)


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


def _parse(doc: dict[str, Any], path: Path) -> Scenario:
    where = str(path)
    allowed = set(_TOP) | {"reference", "options", "limits"}
    unknown = sorted(set(doc) - allowed)
    if unknown:
        raise ScenarioError(f"{where}: unknown key `{unknown[0]}`; allowed: "
                            f"{', '.join(sorted(allowed))}")
    top: dict[str, Any] = {}
    for key, typ in _TOP.items():
        if key in doc:
            top[key] = typed_value(doc, key, typ, where)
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

    kind, ref, samples = read_reference(doc, top, path)

    opt_doc = toml_table(doc, "options", where, required=False)
    extra = sorted(set(opt_doc) - set(_OPTIONS))
    if extra:
        raise ScenarioError(f"{where}: unknown key `options.{extra[0]}`; allowed: "
                            f"{', '.join(_OPTIONS)}")
    opts = {k: typed_value(opt_doc, k, t, f"{where} [options]") for k, t in _OPTIONS.items()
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

    limits = _parse_limits(toml_table(doc, "limits", where, required=False), kind, where)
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
        check_demand(scenario, where)
    check_demand_ceiling(scenario, where)
    return scenario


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
        lo = (typed_value(band, "min", float, f"{where} [limits.{metric}]") if "min" in band
              else None)
        hi = (typed_value(band, "max", float, f"{where} [limits.{metric}]") if "max" in band
              else None)
        if lo is not None and hi is not None and lo > hi:
            raise ScenarioError(
                f"{where}: `limits.{metric}` has `min` {lo:g} above `max` {hi:g}; no value "
                "could pass"
            )
        out.append(Limit(metric, lo, hi))
    return tuple(out)
