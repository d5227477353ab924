"""Output limits: the least-squares saturation, its test, the model file and the free run."""

from __future__ import annotations

import dataclasses
import json
import math
import zipfile

import numpy as np
import pytest

from ebs_surrogate.closedloop.fidelity import surrogate_limits
from ebs_surrogate.data import Dataset
from ebs_surrogate.errors import DataError
from ebs_surrogate.identification.evaluation import evaluate_model
from ebs_surrogate.identification.limits import estimate_limits, fit_limits, lower_limit
from ebs_surrogate.identification.modelfile import dumps_model, load_model, save_model
from ebs_surrogate.runtime.narx import FreeRun, NarxModel, NarxStructure, Term, simulate_guarded
from tests.models import zero_arx
from tests.test_narx import random_params


def pressure_model(limits: tuple[np.ndarray, np.ndarray] | None = None) -> NarxModel:
    """``p`` is a static map of ``u(k-1)`` and ``v(k-1)`` (never fed back); ``v`` is fed back."""
    st = NarxStructure(("u",), ("p", "v"), (Term("u", 1), Term("v", 1)))
    params = random_params((3, 2), 2, seed=5)
    cons = np.array(params.consequents)
    cons[:, :, 0] *= 10.0  # a pressure of some bar
    cons[:, 1, 1] = 0.5  # contracting volume feedback
    params = dataclasses.replace(params, consequents=cons)
    return NarxModel("lim", st, params, 0.001, -np.ones(2), np.ones(2), np.zeros(2),
                     output_lower=np.array([-20.0, -2.0]), output_upper=np.array([20.0, 2.0]),
                     units={"u": "mm", "p": "bar", "v": "cm3"}, output_limits=limits,
                     arx=zero_arx(-np.ones(2), np.ones(2), 2))


def record(model: NarxModel, floor: float | None, noise: float, seed: int) -> Dataset:
    """Inputs in the training range; outputs of ``model`` (``p`` floored) plus noise."""
    rng = np.random.default_rng(seed)
    u = np.clip(np.cumsum(rng.normal(scale=0.05, size=4000)), -1.0, 1.0)
    Y, _, _ = simulate_guarded(model, u[:, None], y0=np.zeros(2))
    if floor is not None:
        Y[1:, 0] = np.maximum(Y[1:, 0], floor)
    Y = Y + rng.normal(scale=noise, size=Y.shape)
    return Dataset(np.arange(u.size) * 0.001, {"u": u, "p": Y[:, 0], "v": Y[:, 1]},
                   name=f"rec{seed}")


def test_lower_limit_is_the_least_squares_optimum() -> None:
    rng = np.random.default_rng(1)
    yhat = rng.normal(scale=2.0, size=300)
    y = np.maximum(yhat + rng.normal(scale=0.3, size=300), -0.5)
    c, gain = lower_limit(y, yhat)
    grid = np.linspace(-6.0, 3.0, 90001)
    costs = np.array([np.sum((y - np.maximum(yhat, g)) ** 2) for g in grid])
    assert c == pytest.approx(grid[np.argmin(costs)], abs=2e-4)
    assert gain == pytest.approx(np.sum((y - yhat) ** 2) - costs.min(), rel=1e-6)
    assert lower_limit(yhat, yhat) == (-math.inf, 0.0)  # nothing to gain: no limit


def test_estimate_finds_a_floor_in_the_data_and_none_where_there_is_none() -> None:
    model = pressure_model()
    p_free = simulate_guarded(model, np.linspace(-1, 1, 50)[:, None])[0][:, 0]
    floor = float(np.quantile(p_free, 0.3))
    floored = [record(model, floor, 0.2, seed) for seed in (1, 2)]
    limits = estimate_limits(model, floored)
    assert limits is not None
    lo, hi = limits
    assert lo[0] == pytest.approx(floor, abs=0.05)  # the noisy data pin it
    assert math.isinf(hi[0]) and math.isinf(lo[1]) and math.isinf(hi[1])  # v is fed back
    assert estimate_limits(model, [record(model, None, 0.2, seed) for seed in (1, 2)]) is None


def test_free_run_holds_the_limit_without_counting_it_as_guard() -> None:
    free = pressure_model()
    U = np.linspace(-1, 1, 400)[:, None]
    Y0, flags0, g0 = simulate_guarded(free, U)
    lo = np.array([float(np.quantile(Y0[1:, 0], 0.25)), -np.inf])
    hi = np.array([float(np.quantile(Y0[1:, 0], 0.9)), np.inf])
    model = pressure_model((lo, hi))
    Y, flags, guarded = simulate_guarded(model, U)
    np.testing.assert_array_equal(Y[1:, 0], np.clip(Y0[1:, 0], lo[0], hi[0]))
    np.testing.assert_array_equal(Y[:, 1], Y0[:, 1])  # the recursion is untouched
    np.testing.assert_array_equal(flags, flags0)
    np.testing.assert_array_equal(guarded, g0)
    held = model.limited_samples(Y[1:])
    assert held.sum() == np.sum((Y0[1:, 0] < lo[0]) | (Y0[1:, 0] > hi[0])) > 0
    run = FreeRun(model)
    for k in range(1, 50):
        assert run.step(U[k - 1])[0] == Y[k, 0]
    assert run.guard_count == int(g0[1:50].sum())
    ds = Dataset(np.arange(400) * 0.001, {"u": U[:, 0], "p": Y0[:, 0], "v": Y0[:, 1]})
    rep = evaluate_model(model, ds)
    assert rep["limited_samples"] == int(held.sum())
    assert rep["arx"] is None or rep["arx"]["limited_samples"] == 0


def test_a_limit_on_a_fed_back_output_enters_the_recursion_and_is_kept_on_its_merit() -> None:
    free = pressure_model()
    U = np.linspace(-1, 1, 400)[:, None]
    Y0 = simulate_guarded(free, U)[0]
    v_rec = record(free, None, 0.0, 1)["v"]
    floor = float(np.quantile(v_rec, 0.4))  # of v, which is fed back
    model = pressure_model((np.array([-np.inf, floor]), np.array([np.inf, np.inf])))
    Y = simulate_guarded(model, U)[0]
    assert np.all(Y[1:, 1] >= floor) and np.any(Y[1:, 1] == floor)
    assert not np.allclose(Y[1:, 0], Y0[1:, 0])  # p sees the held v: the recursion changed
    run = FreeRun(model)
    for k in range(1, 100):
        assert run.step(U[k - 1]).tolist() == Y[k].tolist()
    # records of the limited model: the scan finds the floor of v, and the free run with it
    # (not the run without it, clipped) is what the test accepts it on
    floored = [record(model, None, 0.02, seed) for seed in (1, 2)]
    assert fit_limits(free, floored)[0] is None  # by default only outputs no term feeds back
    limits, runs = fit_limits(free, floored, outputs=["v"])
    assert limits is not None
    assert limits[0][1] == pytest.approx(floor, abs=0.01) and math.isinf(limits[0][0])
    with_limit = dataclasses.replace(free, output_limits=limits)
    for ds, (y, flags, guarded) in zip(floored, runs, strict=True):
        ref = simulate_guarded(with_limit, ds.matrix(["u"]), y0=ds.matrix(["p", "v"])[0])
        np.testing.assert_array_equal(y, ref[0])
        np.testing.assert_array_equal(flags, ref[1])
        np.testing.assert_array_equal(guarded, ref[2])
    # without a floor in the data, none
    assert fit_limits(free, [record(free, None, 0.02, seed) for seed in (1, 2)],
                      outputs=["v"])[0] is None
    with pytest.raises(DataError, match="^`floors`: w is not an output of the model"):
        fit_limits(free, floored, outputs=["w"])


def test_limits_in_the_model_file(tmp_path) -> None:
    model = pressure_model((np.array([-0.4, -np.inf]), np.array([np.inf, np.inf])))
    path = save_model(model, tmp_path / "m.json")
    doc = json.loads(path.read_text())
    assert doc["version"] == 3
    assert doc["output_limits"] == {"lower": [-0.4, None], "upper": [None, None]}
    back = load_model(path)
    assert dumps_model(back) == path.read_text()
    assert back.output_limits is not None and back.output_limits[0][0] == -0.4
    doc["version"] = 2  # a version-2 file has no limits (one with the field is refused)
    del doc["output_limits"]
    (tmp_path / "v2.json").write_text(json.dumps(doc))
    assert load_model(tmp_path / "v2.json").output_limits is None


@pytest.mark.parametrize(("limits", "message"), [
    ({"lower": [1.0, None], "upper": [0.0, None]}, "`lower` exceeds `upper`"),
    ({"lower": [1.0], "upper": [None, None]}, "expected \\(2,\\)"),
    ({"lower": ["a", None], "upper": [None, None]}, "must be a number"),
    ({"lower": [None, None]}, "exactly `lower` and `upper`"),
    # a floor above every training output held the output there at every sample
    ({"lower": [1e6, None], "upper": [None, None]}, "`output_limits` of `p` \\(1e\\+06 to inf\\) "
     "leaves none of its training range"),
])
def test_bad_limits_are_refused_with_the_field(tmp_path, limits, message) -> None:
    from ebs_surrogate.errors import ModelFileError

    doc = json.loads(dumps_model(pressure_model()))
    doc["output_limits"] = limits
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(ModelFileError, match=message):
        load_model(tmp_path / "bad.json")


def test_fidelity_reads_the_limits_shipped_in_an_fmu(tmp_path) -> None:
    model = pressure_model((np.array([-0.4, -np.inf]), np.array([np.inf, np.inf])))
    fmu = tmp_path / "m.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.writestr("resources/model.json", dumps_model(model))
    assert surrogate_limits(fmu) == {"p": (-0.4, math.inf)}
    with zipfile.ZipFile(tmp_path / "other.fmu", "w") as zf:
        zf.writestr("modelDescription.xml", "<x/>")
    assert surrogate_limits(tmp_path / "other.fmu") == {}


@pytest.mark.parametrize("floors", [True, False])
def test_training_estimates_the_floor_unless_told_not_to(floors) -> None:
    from ebs_surrogate.identification.identify import TrainingSettings, train_model

    truth = pressure_model()
    p_free = simulate_guarded(truth, np.linspace(-1, 1, 50)[:, None])[0][:, 0]
    floor = float(np.quantile(p_free, 0.3))
    data = [record(truth, floor, 0.2, seed) for seed in (1, 2)]
    # One rule: a linear model, which cannot bend to the floor by itself (a CANFIS of 3 x 2
    # rules can on these records, and then gets none: the test keeps only what helps).
    settings = TrainingSettings(n_mfs=(1, 1), focus="prediction", max_iter=5, floors=floors)
    model, _ = train_model(data, truth.structure, settings, name="t")
    assert model.provenance["settings"]["floors"] is floors
    if not floors:
        assert model.output_limits is None
        assert all(r["limited_samples"] == 0 for r in model.metrics["training"])
        return
    assert model.output_limits is not None
    assert model.output_limits[0][0] == pytest.approx(floor, abs=0.05)
    assert all(r["limited_samples"] > 0 for r in model.metrics["training"])
