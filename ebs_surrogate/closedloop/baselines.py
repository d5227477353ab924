"""Regression baselines of closed-loop metrics: shipped with the package, overridable per directory.

A baseline file (``ebs_surrogate/closedloop/builtin_baselines/<scenario>.json`` in the package)::

    {"scenario": "step_100bar", "controller": "nominal", "plant": "physics",
     "metrics": {"t90": 0.086, ...},
     "tolerances": {"default": {"rel": 0.05, "abs": 0.0}, "t90": {"rel": 0.05, "abs": 0.003}}}

A metric passes when ``|value - baseline| <= max(abs, rel * |baseline|)`` (plus
:data:`~.scenario_model.TOLERANCE`, 1e-12, as for the scenario limits); a metric that is
``null`` (nan/inf) passes only if the baseline is ``null`` too.  A key the format does not
have -- at the top, under ``tolerances`` (a metric the harness does not compute) or in a
tolerance (``relative`` for ``rel``) -- is refused, as is a ``scenario`` other than the one the
file is used for: ignored, a misspelt tolerance would silently be 0.

Where a baseline comes from (:func:`resolve_baseline`): ``True`` means the shipped baselines
(the nominal controller on the physics plant); a ``.json`` file is used as is; a directory is a
user override -- ``DIR/<scenario>.json`` if it exists, else the shipped baseline of that scenario.
"""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path
from typing import Any

from ..errors import DataError
from ..fileio import atomic_write_text, read_json
from .metrics import STEP_METRICS, TRACKING_METRICS
from .scenario_model import TOLERANCE

__all__ = [
    "BASELINE_KEYS",
    "DEFAULT_TOLERANCES",
    "TOLERANCE_KEYS",
    "BaselineSpec",
    "baseline_dir",
    "check_baseline_fields",
    "check_update",
    "compare_baseline",
    "load_baseline",
    "resolve_baseline",
    "write_baseline",
]

#: ``True`` (the shipped baselines), a directory or a file.
BaselineSpec = bool | str | Path

#: Tolerances written into a new baseline file (``rel`` fraction, ``abs`` in the metric's unit).
DEFAULT_TOLERANCES: dict[str, dict[str, float]] = {
    "default": {"rel": 0.05, "abs": 0.0},
    "dead_time": {"rel": 0.0, "abs": 0.003},
    "rise_time": {"rel": 0.05, "abs": 0.003},
    "t90": {"rel": 0.05, "abs": 0.003},
    "settling_time": {"rel": 0.10, "abs": 0.005},
    "overshoot": {"rel": 0.0, "abs": 1.0},
    "steady_state_error": {"rel": 0.0, "abs": 0.3},
    "iae": {"rel": 0.10, "abs": 0.05},
    "rms_error": {"rel": 0.10, "abs": 0.2},
    "max_error": {"rel": 0.10, "abs": 1.0},
    "peak_command_rate": {"rel": 0.20, "abs": 5.0},
    "min_pressure": {"rel": 0.0, "abs": 0.5},
}


#: The top-level keys of a baseline file (what :func:`write_baseline` writes); any other is
#: refused, as a misspelt key would be ignored.
BASELINE_KEYS = ("scenario", "controller", "plant", "seed", "metrics", "tolerances")

#: The keys of one tolerance.
TOLERANCE_KEYS = ("rel", "abs")


def baseline_dir() -> Path:
    """Directory of the baselines shipped with the package."""
    return Path(str(resources.files("ebs_surrogate.closedloop") / "builtin_baselines"))


def resolve_baseline(baseline: BaselineSpec, scenario: str, *, for_writing: bool = False
                     ) -> Path:
    """The baseline file of ``scenario`` (see the module docstring).

    Parameters
    ----------
    baseline : True, str or Path
        ``True`` for the shipped baselines, a directory or a ``.json`` file.
    scenario : str
        Scenario name.
    for_writing : bool
        Return ``DIR/<scenario>.json`` whether or not it exists (no fallback); refuse ``True``.

    Raises
    ------
    DataError
        No baseline for the scenario, or writing asked of the shipped baselines.
    """
    shipped = baseline_dir() / f"{scenario}.json"
    if baseline is True:
        if for_writing:
            raise DataError("for_writing: the shipped baselines are read-only; give a "
                            "baseline directory or file", argument="for_writing")
        if not shipped.is_file():
            raise DataError(f"baseline: no shipped baseline for scenario `{scenario}`; give a "
                            "baseline directory or file", argument="baseline")
        return shipped
    if baseline is False:
        raise DataError("baseline: expected a directory or file", argument="baseline")
    path = Path(baseline)
    if path.suffix == ".json" and not path.is_dir():
        return _writable(path, path.parent) if for_writing else path
    own = path / f"{scenario}.json"
    if for_writing:
        return _writable(own, path)
    if own.is_file():
        return own
    if not path.is_dir():
        raise DataError(f"baseline {path}: directory not found", argument="baseline")
    if shipped.is_file():
        return shipped
    raise DataError(f"baseline {path}: no baseline for scenario `{scenario}` "
                    f"({own.name} not found, and none is shipped)", argument="baseline")


def _writable(file: Path, directory: Path) -> Path:
    """``file`` if a new baseline may be written there: not a shipped one, in a directory."""
    shipped = baseline_dir().resolve()
    where = directory if str(directory) else Path(".")
    if where.resolve() == shipped or file.resolve().parent == shipped:
        raise DataError(f"baseline {directory if file.parent == directory else file}: the "
                        "shipped baselines are read-only; give another baseline directory or "
                        "file", argument="baseline")
    if not where.is_dir():
        raise DataError(f"baseline {where}: directory not found (create it first)",
                        argument="baseline")
    if file.is_dir():
        raise DataError(f"baseline {file}: is a directory", argument="baseline")
    return file


def load_baseline(path: str | Path, scenario: str | None = None) -> dict[str, Any]:
    """Read a baseline file and check its keys, ``metrics`` and ``tolerances``.

    Parameters
    ----------
    path : path-like
        The baseline file.
    scenario : str, optional
        The scenario it is used for: a ``scenario`` field of the file must name it.

    Raises
    ------
    DataError
        Missing, unreadable, not a JSON object, a key other than :data:`BASELINE_KEYS`, a
        ``scenario`` of another scenario, no (or an empty) ``metrics`` object, a metric of
        another name than the harness computes, or that is not a number or ``null``, or a
        malformed, misspelt or unknown tolerance -- naming the file and the key.
    """
    p = Path(path)
    if not p.exists():
        raise DataError(f"baseline {p} not found")
    doc = read_json(p, f"baseline {p}", DataError)
    check_baseline_fields(doc, p, scenario)
    metrics = doc.get("metrics")
    if not isinstance(metrics, dict) or not metrics:
        raise DataError(f"baseline {p}: `metrics` must be a non-empty object (metric -> value); "
                        "a baseline without metrics would pass every run")
    known = _known_metrics()
    for name, value in metrics.items():
        if name not in known:
            raise DataError(f"baseline {p}: unknown metric `{name}` (the metrics are "
                            f"{', '.join(known)})")
        if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
            raise DataError(f"baseline {p}: metric `{name}` must be a number or null, got "
                            f"{value!r}")
    try:
        _tolerances(doc)
    except DataError as exc:
        raise DataError(f"baseline {p}: {exc}") from None
    return doc


def check_baseline_fields(doc: Any, path: Path, scenario: str | None = None) -> None:
    """Check what a baseline file holds besides its metric values: a JSON object of
    :data:`BASELINE_KEYS` only, a ``scenario`` (if given) naming ``scenario``, and
    ``tolerances`` of known metrics (or ``default``), each ``{"rel": x, "abs": y}``.

    Raises
    ------
    DataError
        Naming ``path`` and the key.
    """
    if not isinstance(doc, dict):
        raise DataError(f"baseline {path}: expected a JSON object")
    for key in doc:
        if key not in BASELINE_KEYS:
            raise DataError(f"baseline {path}: unknown key `{key}` (the keys are "
                            f"{', '.join(BASELINE_KEYS)})")
    if "scenario" in doc:
        name = doc["scenario"]
        if not isinstance(name, str):
            raise DataError(f"baseline {path}: `scenario` must be a string, got {name!r}")
        if scenario is not None and name != scenario:
            raise DataError(f"baseline {path}: `scenario` is `{name}`, but the file is used "
                            f"for scenario `{scenario}`")
    tols = doc.get("tolerances", {})
    if not isinstance(tols, dict):
        raise DataError(f"baseline {path}: `tolerances` must be an object")
    known = _known_metrics()
    for name, tol in tols.items():
        if name != "default" and name not in known:
            raise DataError(f"baseline {path}: unknown metric `{name}` in `tolerances` (the "
                            f"metrics are default, {', '.join(known)})")
        for key in tol if isinstance(tol, dict) else ():
            if key not in TOLERANCE_KEYS:
                raise DataError(f"baseline {path}: unknown key `{key}` in the tolerance of "
                                f"`{name}` (the keys are rel, abs)")
        try:
            _tolerance(tol, name)
        except DataError as exc:
            raise DataError(f"baseline {path}: {exc}") from None


def check_update(path: Path, scenario: str) -> None:
    """Before a run whose metrics replace the baseline ``path`` (``--update-baseline``): the
    file it replaces, if any, must be a baseline of ``scenario`` with valid keys and tolerances
    (they are kept, and a file the tool writes must read back); its metrics may be missing.

    Raises
    ------
    DataError
        Naming ``path`` and the key.
    """
    if path.is_file():
        check_baseline_fields(read_json(path, f"baseline {path}", DataError), path, scenario)


def _known_metrics() -> dict[str, Any]:
    return {**STEP_METRICS, **TRACKING_METRICS}


def _tolerances(baseline: dict[str, Any]) -> dict[str, tuple[float, float]]:
    """``(rel, abs)`` of each metric of ``baseline`` (with the default where none is given)."""
    ref = baseline.get("metrics")
    if not isinstance(ref, dict):
        raise DataError("baseline has no `metrics` object")
    tols = baseline.get("tolerances", {})
    if not isinstance(tols, dict):
        raise DataError("`tolerances` must be an object")
    default = tols.get("default", DEFAULT_TOLERANCES["default"])
    return {name: _tolerance(tols.get(name, default), name) for name in ref}


def _tolerance(tol: Any, name: str) -> tuple[float, float]:
    """``(rel, abs)`` of one tolerance entry."""
    if not isinstance(tol, dict):
        raise DataError(f"tolerance of `{name}` must be {{'rel': x, 'abs': y}}")
    for key in TOLERANCE_KEYS:
        value = tol.get(key, 0.0)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise DataError(f"tolerance `{key}` of `{name}` must be a number, got {value!r}")
    rel, abs_ = float(tol.get("rel", 0.0)), float(tol.get("abs", 0.0))
    if not (math.isfinite(rel) and math.isfinite(abs_) and rel >= 0 and abs_ >= 0):
        raise DataError(f"tolerance of `{name}` must be finite numbers >= 0")
    return rel, abs_


def compare_baseline(metrics: dict[str, float | None], baseline: dict[str, Any]) -> dict[str, Any]:
    """Compare metrics with a baseline document (see the module docstring).

    Returns
    -------
    dict
        ``checks`` (metric → ``{"value", "baseline", "tolerance", "pass"}``) and ``passed``.

    Raises
    ------
    DataError
        If the baseline lacks ``metrics`` or has malformed tolerances.
    """
    checks: dict[str, Any] = {}
    for name, (rel, abs_) in _tolerances(baseline).items():
        b = baseline["metrics"][name]
        value = metrics.get(name)
        if b is None or value is None:
            ok = b is None and value is None
            bound = None
        else:
            bound = max(abs_, rel * abs(float(b)))
            ok = abs(float(value) - float(b)) <= bound + TOLERANCE
        checks[name] = {"value": value, "baseline": b, "tolerance": bound, "pass": bool(ok)}
    return {"checks": checks, "passed": all(c["pass"] for c in checks.values())}


def write_baseline(path: str | Path, *, scenario: str, controller: str, plant: str, seed: int,
                   metrics: dict[str, float | None]) -> None:
    """Write a new baseline atomically, keeping the tolerances of the file it replaces.

    Raises
    ------
    DataError
        If ``metrics`` is empty (a run that did not complete has none to keep).
    """
    p = Path(path)
    if not metrics:
        raise DataError(f"baseline {p}: no metrics to write", argument="baseline")
    tolerances: Any = DEFAULT_TOLERANCES
    try:  # the old file may be one this check now refuses (e.g. without metrics)
        old = json.loads(p.read_text(encoding="utf-8")) if p.is_file() else None
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        old = None
    if isinstance(old, dict) and isinstance(old.get("tolerances"), dict):
        tolerances = old["tolerances"]
    doc = {"scenario": scenario, "controller": controller, "plant": plant, "seed": seed,
           "metrics": metrics, "tolerances": tolerances}
    atomic_write_text(p, json.dumps(doc, indent=2) + "\n")
