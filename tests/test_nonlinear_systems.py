"""CANFIS against the ARX in free run on simulated nonlinear benchmark systems.

The systems are those of ``benchmarks/systems.py`` (loaded by path: they are benchmark code,
not part of the package), at short record lengths so that each trains in seconds.  Every
comparison is against a baseline trained or scored in the same test: the prediction-focus fit
of the same structure, partition and data, and the linear ARX of the same regressors that the
model carries.  ``window=150`` keeps the output-error recursion short (the windows are still
several settling times of both systems long).
"""

from __future__ import annotations

import importlib.util
import sys
import warnings
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from ebs_surrogate.errors import DataError
from ebs_surrogate.identification.evaluation import evaluate_model
from ebs_surrogate.identification.identify import TrainingSettings, train_model

# Every test here trains models on simulated nonlinear systems.
pytestmark = pytest.mark.slow


def _load_bench() -> ModuleType:
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_nonlinear.py"
    spec = importlib.util.spec_from_file_location("bench_nonlinear", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


bench = _load_bench()

#: Clearly nonlinear systems and the fraction of their full record lengths used here.
CASES = {"cascaded_tanks": 0.5, "silverbox": 0.075}
WINDOW = 150


def _train(name: str, records: tuple[Any, ...], focus: str, **settings: Any) -> dict[str, Any]:
    st = bench.structure_of(name)
    n_mfs = settings.pop("n_mfs", bench.partition(st))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, _ = train_model([records[0]], st, TrainingSettings(
            n_mfs=n_mfs, focus=focus, window=WINDOW, **settings), name=name)
    return evaluate_model(model, records[2])


@pytest.fixture(scope="module", params=sorted(CASES))
def fitted(request: pytest.FixtureRequest) -> tuple[str, dict[str, Any], dict[str, Any]]:
    """(system, test report of the prediction focus, test report of the simulation focus)."""
    name = request.param
    records = bench.make_records(name, seed=0, scale=CASES[name])
    return name, _train(name, records, "prediction"), _train(name, records, "simulation")


def _fit(rep: dict[str, Any], out: str) -> float:
    return float(rep["outputs"][out]["fit_percent"])


def _arx_fit(rep: dict[str, Any], out: str) -> float:
    return float(rep["arx"]["outputs"][out]["fit_percent"])


def test_simulation_focus_beats_prediction_focus_in_free_run(fitted: Any) -> None:
    name, pred, sim = fitted
    for out in bench.SYSTEMS[name].outputs:
        assert _fit(sim, out) > _fit(pred, out), (name, out, _fit(sim, out), _fit(pred, out))


def test_simulation_focus_beats_the_arx_of_the_same_regressors(fitted: Any) -> None:
    name, _, sim = fitted
    for out in bench.SYSTEMS[name].outputs:
        assert _fit(sim, out) > _arx_fit(sim, out), (name, out, _fit(sim, out),
                                                     _arx_fit(sim, out))
    assert not any("WORSE" in v for v in sim["verdicts"]), sim["verdicts"]


def test_no_free_run_diverges(fitted: Any) -> None:
    name, pred, sim = fitted
    for rep in (pred, sim, pred["arx"], sim["arx"]):
        assert not rep["diverged"], name
        assert all(abs(_fit(rep, o)) < 1e3 for o in bench.SYSTEMS[name].outputs)


def test_a_bad_partition_is_reported_not_silent() -> None:
    """81 rules on 510 samples with almost no shrinkage: worse than the ARX, and said so."""
    name = "cascaded_tanks"
    records = bench.make_records(name, seed=0, scale=0.5)
    rep = _train(name, records, "prediction", n_mfs=(3, 3, 3, 3), ridge=1e-9, max_iter=10)
    out = bench.SYSTEMS[name].outputs[0]
    worse = not _fit(rep, out) >= _arx_fit(rep, out)
    assert rep["diverged"] or worse, (rep["diverged"], _fit(rep, out), _arx_fit(rep, out))
    if rep["diverged"]:
        assert any("DIVERGES" in v for v in rep["verdicts"]), rep["verdicts"]
    if worse:
        assert any("WORSE than the linear ARX" in v for v in rep["verdicts"]), rep["verdicts"]


def test_more_consequents_than_samples_is_a_clear_error_or_a_fit() -> None:
    name = "cascaded_tanks"
    records = bench.make_records(name, seed=0, scale=0.25)  # 300 samples, 405 consequents
    try:
        _train(name, records, "prediction", n_mfs=(3, 3, 3, 3), max_iter=2)
    except DataError:
        pass
