"""The closed-loop job behind ``ebs-surrogate closed-loop``: run, score, compare, write files.

:func:`run_closed_loop_job` runs one scenario against one plant FMU and writes
``result.csv``, ``metrics.json`` and ``response.png``.  Scoring (:func:`evaluate`) and the
surrogate-vs-reference checks (:data:`FIDELITY_TARGETS`) are shared with
:mod:`ebs_surrogate.fidelity`.

Baseline files (``sims/baselines/<scenario>.json``)::

    {"scenario": "step_100bar", "controller": "nominal",
     "metrics": {"t90": 0.086, ...},
     "tolerances": {"default": {"rel": 0.05, "abs": 0.0}, "t90": {"rel": 0.05, "abs": 0.003}}}

A metric passes when ``|value - baseline| <= max(abs, rel * |baseline|)``; a metric that is
``null`` (nan/inf) passes only if the baseline is ``null`` too.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .controllers import make_controller
from .errors import DataError, EbsError, FmuError
from .fileio import atomic_write_text, ensure_writable_dir
from .harness import ClosedLoopResult, FmuPlant, run_closed_loop
from .metrics import step_metrics, tracking_metrics
from .scenarios import Scenario, load_scenario

__all__ = [
    "run_closed_loop_job",
    "evaluate",
    "compare_baseline",
    "write_result_csv",
    "build_physics_fmu",
    "DEFAULT_TOLERANCES",
    "FIDELITY_TARGETS",
]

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

#: Surrogate-vs-physics targets: ``(kind, bound)`` with kind ``rel`` (fraction), ``pp`` (points
#: of a percentage) or ``rel_or_abs`` (fraction, or the absolute bound in bar if that is larger).
FIDELITY_TARGETS: dict[str, tuple[str, float] | tuple[str, float, float]] = {
    "rise_time": ("rel", 0.10),
    "t90": ("rel", 0.10),
    "overshoot": ("pp", 2.0),
    "rms_error": ("rel_or_abs", 0.20, 0.5),
}

_CSV_COLUMNS = ("time", "reference", "plunger_cmd", "actuator_pressure", "actuator_volume")


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def evaluate(result: ClosedLoopResult, scenario: Scenario) -> dict[str, Any]:
    """Metrics of a run and the verdict of every scenario limit.

    Returns
    -------
    dict
        ``metrics`` (name → value, ``None`` for nan/inf), ``limits`` (name → ``{"min", "max",
        "value", "pass"}``), ``passed`` (every limit passed and the run completed).
    """
    metrics: dict[str, float] = {}
    t = result.time
    if np.count_nonzero(t >= scenario.eval_start - 1e-12) >= 2:
        metrics.update(
            tracking_metrics(
                t, result.reference, result.pressure, result.command, t_start=scenario.eval_start
            )
        )
        step = scenario.step
        if step is not None and np.count_nonzero(t >= step[0] - 1e-12) >= 3:
            t_step, initial, final = step
            metrics.update(
                step_metrics(result.time, result.pressure, t_step=t_step, initial=initial,
                             final=final)
            )
    limits: dict[str, Any] = {}
    for limit in scenario.limits:
        value = metrics.get(limit.metric, math.nan)
        limits[limit.metric] = {
            "min": limit.min,
            "max": limit.max,
            "value": _finite_or_none(value),
            "pass": bool(result.ok and limit.check(value)),
        }
    passed = result.ok and all(v["pass"] for v in limits.values())
    return {
        "metrics": {k: _finite_or_none(v) for k, v in metrics.items()},
        "limits": limits,
        "passed": bool(passed),
    }


def _load_json(path: Path, what: str) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataError(f"{what} {path} not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"{what} {path}: cannot read: {exc}") from None
    if not isinstance(doc, dict):
        raise DataError(f"{what} {path}: expected a JSON object")
    return doc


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
    ref = baseline.get("metrics")
    if not isinstance(ref, dict):
        raise DataError("baseline has no `metrics` object")
    tols = baseline.get("tolerances", {})
    if not isinstance(tols, dict):
        raise DataError("baseline `tolerances` must be an object")
    default = tols.get("default", DEFAULT_TOLERANCES["default"])
    checks: dict[str, Any] = {}
    for name, b in ref.items():
        tol: Any = tols.get(name, default)
        try:
            rel, abs_ = float(tol.get("rel", 0.0)), float(tol.get("abs", 0.0))
        except (AttributeError, TypeError, ValueError):
            raise DataError(
                f"baseline tolerance of `{name}` must be {{'rel': x, 'abs': y}}"
            ) from None
        value = metrics.get(name)
        if b is None or value is None:
            ok = b is None and value is None
            bound = None
        else:
            bound = max(abs_, rel * abs(float(b)))
            ok = abs(float(value) - float(b)) <= bound + 1e-12
        checks[name] = {"value": value, "baseline": b, "tolerance": bound, "pass": bool(ok)}
    return {"checks": checks, "passed": all(c["pass"] for c in checks.values())}


def write_result_csv(result: ClosedLoopResult, path: str | Path) -> None:
    """Write ``time, reference, plunger_cmd, actuator_pressure, actuator_volume`` atomically."""
    data = np.column_stack(
        [result.time, result.reference, result.command, result.outputs["actuator_pressure"],
         result.outputs["actuator_volume"]]
    )
    buf = io.StringIO()
    buf.write(",".join(_CSV_COLUMNS) + "\n")
    np.savetxt(buf, data, delimiter=",", fmt="%.9g")
    atomic_write_text(path, buf.getvalue())


@contextlib.contextmanager
def build_physics_fmu() -> Iterator[Path]:
    """Build the physics plant FMU into a temporary directory; yield its path."""
    from .fmu_export import export_physics_fmu

    with tempfile.TemporaryDirectory(prefix="ebs-physics-") as tmp:
        try:
            path = export_physics_fmu(Path(tmp) / "ActuatorPhysics.fmu")
        except EbsError:
            raise
        except Exception as exc:  # the exporter may surface pythonfmu/build errors
            raise FmuError(f"cannot build the physics plant FMU: {exc}") from None
        yield Path(path)


@contextlib.contextmanager
def _plant_fmu(plant: str | Path) -> Iterator[Path]:
    if str(plant) == "physics":
        with build_physics_fmu() as path:
            yield path
    else:
        path = Path(plant)
        if not path.is_file():
            raise FmuError(f"--plant {path}: FMU not found (give an .fmu file or `physics`)")
        yield path


def _run(fmu_path: Path, scenario: Scenario, controller: str, seed: int, label: str
         ) -> ClosedLoopResult:
    ctrl = make_controller(controller, dt=scenario.sample_time)
    with FmuPlant(fmu_path, dt=scenario.sample_time) as plant:
        result = run_closed_loop(ctrl, plant, scenario, seed=seed, plant_name=label)
        if plant.extrapolated:
            result.info["extrapolated"] = True
    return result


def _baseline_path(baseline: str | Path, scenario: Scenario) -> Path:
    path = Path(baseline)
    return path / f"{scenario.name}.json" if path.is_dir() or path.suffix != ".json" else path


def run_closed_loop_job(
    plant: str,
    scenario: str,
    out_dir: str | Path,
    *,
    controller: str = "nominal",
    baseline: str | Path | None = None,
    update_baseline: bool = False,
    seed: int = 0,
) -> int:
    """Run one scenario against one plant; write ``result.csv``, ``metrics.json``, ``response.png``.

    Parameters
    ----------
    plant : str
        Path of a plant FMU, or ``"physics"`` to build the physics plant FMU on the fly.
    scenario : str
        Shipped scenario name or path of a scenario TOML file.
    out_dir : path-like
        Output directory (created if needed).
    controller : {"nominal", "detuned"}
        Controller under test.
    baseline : path-like, optional
        Baseline directory (``<dir>/<scenario>.json`` is used) or file to compare the metrics
        with, e.g. ``sims/baselines``.
    update_baseline : bool
        Write the metrics of this run as the new baseline (keeping the file's tolerances) instead
        of comparing.  Needs ``baseline``.
    seed : int
        Seed of the measurement noise.

    Returns
    -------
    int
        0 if every limit (and the baseline comparison) passed, 1 otherwise.

    Raises
    ------
    EbsError
        ``ScenarioError``, ``FmuError`` or ``DataError`` for bad input, with a one-line message.
    """
    if update_baseline and baseline is None:
        raise DataError("--update-baseline needs --baseline DIR|FILE")
    sc = load_scenario(scenario)
    make_controller(controller, dt=sc.sample_time)  # fail on a bad name before any build
    out = ensure_writable_dir(out_dir, option="--out")
    base_doc: dict[str, Any] | None = None
    base_path = _baseline_path(baseline, sc) if baseline is not None else None
    if base_path is not None and not update_baseline:
        base_doc = _load_json(base_path, "baseline")
    with _plant_fmu(plant) as fmu_path:
        label = "physics" if str(plant) == "physics" else Path(plant).name
        result = _run(fmu_path, sc, controller, seed, label)
    report = evaluate(result, sc)
    doc: dict[str, Any] = {
        "scenario": sc.name,
        "description": sc.description,
        "plant": str(plant),
        "controller": controller,
        "seed": seed,
        "completed": result.ok,
        "message": result.message,
        **report,
        "baseline": None,
    }
    if result.info:
        doc["info"] = result.info
    passed = report["passed"]
    if base_path is not None and update_baseline:
        tolerances = DEFAULT_TOLERANCES
        if base_path.is_file():
            old = _load_json(base_path, "baseline")
            if isinstance(old.get("tolerances"), dict):
                tolerances = old["tolerances"]
        new = {"scenario": sc.name, "controller": controller, "plant": str(plant), "seed": seed,
               "metrics": report["metrics"], "tolerances": tolerances}
        atomic_write_text(base_path, json.dumps(new, indent=2) + "\n")
        doc["baseline"] = {"file": str(base_path), "updated": True}
    elif base_doc is not None:
        cmp = compare_baseline(report["metrics"], base_doc)
        doc["baseline"] = {"file": str(base_path), **cmp}
        passed = passed and cmp["passed"]
    doc["passed"] = bool(passed)
    write_result_csv(result, out / "result.csv")
    atomic_write_text(out / "metrics.json", json.dumps(doc, indent=2) + "\n")
    from .plots import new_figure, plot_closed_loop, save_figure

    fig, axes = new_figure(2)
    plot_closed_loop(result, axes)
    save_figure(fig, out / "response.png")
    return 0 if passed else 1


def _fidelity_checks(phys: dict[str, Any], surr: dict[str, Any]) -> dict[str, Any]:
    checks: dict[str, Any] = {}
    for name, target in FIDELITY_TARGETS.items():
        a, b = phys.get(name), surr.get(name)
        if name not in phys and name not in surr:
            continue
        if a is None or b is None:
            checks[name] = {"physics": a, "surrogate": b, "difference": None,
                            "bound": None, "pass": a is None and b is None}
            continue
        diff = float(b) - float(a)
        if target[0] == "rel":
            bound = target[1] * abs(float(a))
        elif target[0] == "pp":
            bound = target[1]
        else:
            bound = max(target[1] * abs(float(a)), target[2])  # type: ignore[misc]
        checks[name] = {"physics": a, "surrogate": b, "difference": diff, "bound": bound,
                        "pass": abs(diff) <= bound + 1e-12}
    return checks
