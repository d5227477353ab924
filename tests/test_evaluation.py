"""Scoring a model on a record: the range excursions of the record's regressors."""

from __future__ import annotations

import numpy as np
import pytest

from ebs_surrogate.data import Dataset
from ebs_surrogate.identification.evaluation import evaluate_model, range_excursions

from .models import TS, UNITS, paper_model


def _record(pedal: np.ndarray, mc: np.ndarray) -> Dataset:
    n = pedal.size
    signals = {"pedal_travel": pedal, "mc_pressure": mc,
               "actuator_volume": np.zeros(n), "actuator_pressure": np.zeros(n)}
    return Dataset(np.arange(n) * TS, signals, {k: UNITS[k] for k in signals}, name="rec")


def test_range_excursions_name_the_term_its_reach_and_both_sides():
    model = paper_model()  # trained ranges: pedal [0, 10], mc [0, 5]
    n = 201
    pedal = np.linspace(-1.0, 12.0, n)  # 1 below, 2 above the range (a span of 10)
    mc = np.full(n, 2.5)
    found = range_excursions(model, _record(pedal, mc))
    assert [e["term"] for e in found] == ["pedal_travel(k-1)"]
    e = found[0]
    x = pedal[:-1]  # the regressor rows use pedal(k-1), k = 1 .. n-1
    assert e["min"] == pytest.approx(x.min()) and e["max"] == pytest.approx(x.max())
    assert (e["lower"], e["upper"]) == (0.0, 10.0)
    assert e["below"] == pytest.approx(np.mean(x < 0.0))
    assert e["above"] == pytest.approx(np.mean(x > 10.0))
    assert e["beyond"] == pytest.approx((x.max() - 10.0) / 10.0)


def test_a_record_inside_the_training_range_has_no_excursions_and_evaluate_reports_them():
    model = paper_model()
    n = 101
    inside = _record(np.linspace(0.0, 10.0, n), np.linspace(0.0, 5.0, n))
    assert range_excursions(model, inside) == []
    assert evaluate_model(model, inside)["excursions"] == []
    wide = _record(np.linspace(0.0, 10.0, n), np.linspace(-5.0, 5.0, n))
    rep = evaluate_model(model, wide)
    assert [e["term"] for e in rep["excursions"]] == ["mc_pressure(k-1)"]
    assert rep["excursions"][0]["below"] > 0.4


def _fits(value: float) -> dict:
    return {"y": {"fit_percent": value}}


def test_the_arx_baseline_is_the_better_of_its_guarded_and_plain_run():
    """Data far outside the training range: the guard can cost a linear ARX more than it saves
    (a helper measured 19.1 % guarded, 66.9 % plain); CANFIS is compared with the stronger."""
    from ebs_surrogate.identification.evaluation import _verdicts

    rep = {"data": "far.csv", "n_samples": 1000, "diverged": False, "guarded_samples": 0,
           "outputs": _fits(19.48),
           "arx": {"outputs": _fits(19.09), "unguarded_outputs": _fits(66.87)}}
    worse = [v for v in _verdicts(rep) if "WORSE" in v]
    assert worse == ["the CANFIS free run on far.csv is WORSE than the linear ARX of the same "
                     "regressors (y 19.48 % vs ARX 66.87 % (its run without the guard))"]
    # a plain run that is worse, or diverged (None in JSON), leaves the guarded baseline
    for plain in (_fits(5.0), _fits(float("nan")), None):
        rep["arx"]["unguarded_outputs"] = plain
        assert not any("WORSE" in v for v in _verdicts(rep))
    rep["outputs"] = _fits(19.0)
    assert any("y 19.00 % vs ARX 19.09 %)" in v for v in _verdicts(rep))


def test_worse_than_the_arx_means_by_at_least_the_printed_resolution():
    """A model that kept the ARX matches it to rounding: "WORSE" was printed beside two equal
    numbers ("CA 28.60 % vs ARX 28.60 %")."""
    from ebs_surrogate.identification.evaluation import _verdicts

    rep = {"data": "t.csv", "n_samples": 100, "diverged": False, "guarded_samples": 0,
           "outputs": _fits(28.6012), "arx": {"outputs": _fits(28.6049)}}
    assert not any("WORSE" in v for v in _verdicts(rep))
    rep["outputs"] = _fits(28.59)
    assert any("(y 28.59 % vs ARX 28.60 %)" in v for v in _verdicts(rep))


def test_the_fit_table_gives_the_plain_arx_fit_the_verdicts_compare_with():
    """The table's ARX column is the guarded run; where the plain run is the baseline, a line
    under the table gives it (the table said -58.93 %, the verdict -4.35 %, unexplained)."""
    from ebs_surrogate.cli.train import fit_table

    rec = {"data": "test.csv", "outputs": _fits(-95.12),
           "arx": {"outputs": _fits(-58.93), "unguarded_outputs": _fits(-4.35)}}
    lines = fit_table([rec], {})
    assert lines[-1] == ("  the ARX's free run without the guard fits better (test.csv y "
                         "-4.35 %); the verdicts compare with that")
    rec["arx"]["unguarded_outputs"] = _fits(-70.0)
    assert "without the guard" not in fit_table([rec], {})[-1]


def test_evaluate_scores_the_arx_without_its_guard_where_it_acted():
    import dataclasses

    from ebs_surrogate.runtime import canfis

    arx = canfis.CanfisParams((1, 1), (np.zeros(1),) * 2, (np.ones(1),) * 2,
                              np.random.default_rng(8).normal(size=(1, 3, 2)))
    model = dataclasses.replace(paper_model(), arx=arx)
    inside = _record(np.linspace(1, 9, 300), np.linspace(0.5, 4.5, 300))
    far = _record(np.linspace(-40, 80, 300), np.linspace(-40, 200, 300))
    rng = np.random.default_rng(2)
    far = Dataset(far.time, {**far.signals, "actuator_volume": rng.normal(size=300),
                             "actuator_pressure": rng.normal(size=300)}, far.units, name="far")
    rep = evaluate_model(model, inside)
    assert "unguarded_outputs" not in rep  # only the baseline gets it
    assert rep["arx"]["guarded_samples"] == 0 and rep["arx"]["unguarded_outputs"] is None
    rep = evaluate_model(model, far)
    base = rep["arx"]
    assert base["guarded_samples"] > 0
    plain = base["unguarded_outputs"]
    assert set(plain) == set(model.structure.outputs)
    assert all(plain[o]["fit_percent"] != base["outputs"][o]["fit_percent"] for o in plain)


def test_a_free_run_starts_from_the_records_first_samples_not_from_rest():
    # A record cut from the middle of a model's own run (not at rest): started from the
    # record's first max_lag samples, the free run is that run, bit for bit, and its fit is
    # 100 %; started from the first sample held (as before), it began with a transient.
    from ebs_surrogate.identification.regressors import free_run_guarded
    from ebs_surrogate.runtime.narx import simulate

    from .test_narx import dynamic_model

    model = dynamic_model()
    assert model.structure.max_lag == 2
    u = np.sin(np.arange(400) * 0.05)[:, None] * 0.8
    Y, _ = simulate(model, u, y0=[0.3, -0.2])
    cut = slice(150, 400)
    ds = Dataset(np.arange(250) * model.sample_time,
                 {"u": u[cut, 0], "y1": Y[cut, 0], "y2": Y[cut, 1]})
    yhat, flags, guarded = free_run_guarded(model, ds)
    np.testing.assert_array_equal(yhat, Y[cut])
    assert not flags[:2].any() and not guarded.any()
    report = evaluate_model(model, ds)
    assert all(report["outputs"][o]["fit_percent"] == 100.0 for o in ("y1", "y2"))
    # The FMU's start (an initial output, nothing before it) is still there with y0.
    held, _, _ = free_run_guarded(model, ds, y0=Y[150])
    assert np.abs(held - Y[cut]).max() > 1e-6


def test_the_free_run_fit_scores_the_samples_the_model_computes():
    # The given first rows (the record's state, or the first sample) match the measurement by
    # construction; scored with the rest they inflated the fit, the more the shorter the record.
    from ebs_surrogate.identification.regressors import free_run_guarded
    from ebs_surrogate.metrics import fit_percent
    from ebs_surrogate.runtime.narx import simulate

    from .test_narx import dynamic_model

    model = dynamic_model()
    lag = model.structure.max_lag
    u = np.sin(np.arange(300) * 0.07)[:, None] * 0.8
    Y, _ = simulate(model, u, y0=[0.3, -0.2])
    y = Y + 0.02 * np.random.default_rng(4).standard_normal(Y.shape)
    ds = Dataset(np.arange(40) * model.sample_time,
                 {"u": u[100:140, 0], "y1": y[100:140, 0], "y2": y[100:140, 1]})
    for start, head, y0 in (("record", lag, None), ("initial", 1, y[100])):
        yhat, _, _ = free_run_guarded(model, ds, y0=y0)
        report = evaluate_model(model, ds, start=start)
        assert report["start"] == start
        for j, o in enumerate(("y1", "y2")):
            got = report["outputs"][o]["fit_percent"]
            assert got == pytest.approx(fit_percent(y[100 + head:140, j], yhat[head:, j]),
                                        rel=1e-12)
            assert abs(got - fit_percent(y[100:140, j], yhat[:, j])) > 1e-3
