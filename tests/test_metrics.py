"""Tests of the metrics on analytic signals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ebs_surrogate.closedloop.metrics import step_metrics, tracking_metrics
from ebs_surrogate.errors import DataError
from ebs_surrogate.metrics import fit_percent, max_abs_error, nrmse, rmse

DT = 1e-5


def test_first_order_step_metrics():
    tau = 0.02
    t = np.arange(0, 0.5, DT)
    y = 100.0 * (1 - np.exp(-np.maximum(t - 0.1, 0.0) / tau))
    m = step_metrics(t, y, t_step=0.1, initial=0.0, final=100.0)
    assert m["t90"] == pytest.approx(tau * math.log(10), abs=2 * DT)
    assert m["rise_time"] == pytest.approx(tau * math.log(9), abs=2 * DT)
    assert m["overshoot"] == 0.0
    assert m["settling_time"] == pytest.approx(tau * math.log(50), abs=2 * DT)
    assert m["dead_time"] == pytest.approx(-tau * math.log(0.95), abs=2 * DT)
    assert m["steady_state_error"] == pytest.approx(0.0, abs=1e-3)


def test_second_order_overshoot():
    zeta, wn = 0.5, 60.0
    t = np.arange(0, 1.0, DT)
    wd = wn * math.sqrt(1 - zeta**2)
    k = zeta / math.sqrt(1 - zeta**2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + k * np.sin(wd * t))
    m = step_metrics(t, 20 + 10 * y, t_step=0.0, initial=20.0, final=30.0)
    assert m["overshoot"] == pytest.approx(100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)),
                                           rel=1e-3)


def test_negative_step_and_unreached_step():
    t = np.arange(0, 0.3, 1e-3)
    y = 100 - 90 * (1 - np.exp(-t / 0.01))
    m = step_metrics(t, y, t_step=0.0, initial=100.0, final=10.0)
    assert m["t90"] == pytest.approx(0.01 * math.log(10), abs=1.5e-3)
    assert m["overshoot"] == 0.0
    m = step_metrics(t, 0.5 * y, t_step=0.0, initial=0.0, final=100.0)
    assert m["t90"] == math.inf and math.isnan(m["rise_time"])


def test_step_metrics_validation():
    t = np.arange(10.0)
    with pytest.raises(DataError, match="non-zero amplitude"):
        step_metrics(t, t, t_step=0.0, initial=1.0, final=1.0)
    with pytest.raises(DataError, match="expected"):
        step_metrics(t, t[:5], t_step=0.0, initial=0.0, final=1.0)
    with pytest.raises(DataError, match="fewer than 3 samples"):
        step_metrics(t, t, t_step=9.0, initial=0.0, final=1.0)


def test_tracking_metrics_constant_error():
    t = np.arange(0, 1.0 + 1e-9, 1e-3)
    ref = np.full_like(t, 10.0)
    y = ref - 2.0
    u = 3.0 * t
    m = tracking_metrics(t, ref, y, u)
    assert m["iae"] == pytest.approx(2.0, rel=1e-9)
    assert m["rms_error"] == pytest.approx(2.0)
    assert m["max_error"] == pytest.approx(2.0)
    assert m["peak_command_rate"] == pytest.approx(3.0)
    assert m["min_pressure"] == pytest.approx(8.0)
    with pytest.raises(DataError, match="`y` has shape"):
        tracking_metrics(t, ref, y[:3], u)


def test_identification_metrics():
    rng = np.random.default_rng(0)
    y = rng.normal(size=(200, 2))
    assert np.allclose(fit_percent(y, y), 100.0)
    assert np.allclose(fit_percent(y, np.tile(y.mean(axis=0), (200, 1))), 0.0)
    yhat = y + 0.1
    assert np.allclose(rmse(y, yhat), 0.1)
    assert np.allclose(max_abs_error(y, yhat), 0.1)
    assert np.allclose(nrmse(y, yhat), 0.1 / (y.max(axis=0) - y.min(axis=0)))
    assert isinstance(fit_percent(y[:, 0], yhat[:, 0]), float)
    with pytest.raises(DataError, match=r"`yhat` has shape \(200,\), expected \(200, 2\)"):
        rmse(y, y[:, 0])
