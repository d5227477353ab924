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
