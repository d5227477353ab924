"""Tests of the scikit-learn style CanfisRegressor."""

from __future__ import annotations

import numpy as np
import pytest

from ebs_surrogate.errors import DataError, NotFittedError
from ebs_surrogate.estimator import CanfisRegressor


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (300, 2))
    Y = np.column_stack([np.sin(2 * X[:, 0]) + X[:, 1] ** 2, X[:, 0] * X[:, 1]])
    return X, Y


def test_predict_before_fit_raises():
    with pytest.raises(NotFittedError, match="not fitted yet"):
        CanfisRegressor().predict(np.zeros((3, 2)))


def test_init_only_stores_and_get_set_params():
    est = CanfisRegressor(3, max_iter=7)
    assert est.get_params() == {"n_mfs": 3, "max_iter": 7, "tol": 1e-7, "gtol": 1e-9,
                                "ridge": 0.0, "min_width_fraction": 1e-3}
    assert est.set_params(n_mfs=(2, 3)) is est and est.n_mfs == (2, 3)
    with pytest.raises(ValueError, match="invalid parameter `nmfs`"):
        est.set_params(nmfs=2)
    with pytest.raises(TypeError):
        CanfisRegressor(3, maxiter=2)  # type: ignore[call-arg]
    assert not hasattr(est, "params_")


def test_fit_predict_score_multi_output(data):
    X, Y = data
    est = CanfisRegressor(3, max_iter=500, tol=1e-6).fit(X, Y)
    assert est.n_features_in_ == 2 and est.n_outputs_ == 2
    assert est.result_.success
    assert est.predict(X).shape == (300, 2)
    assert est.score(X, Y) > 0.999


def test_one_dimensional_y_gives_one_dimensional_predictions(data):
    X, Y = data
    est = CanfisRegressor(3).fit(X, Y[:, 0], X_val=X[:50], Y_val=Y[:50, 0])
    pred = est.predict(X)
    assert pred.shape == (300,)
    ss_res = np.sum((Y[:, 0] - pred) ** 2)
    ss_tot = np.sum((Y[:, 0] - Y[:, 0].mean()) ** 2)
    assert est.score(X, Y[:, 0]) == pytest.approx(1 - ss_res / ss_tot)


def test_predict_rejects_wrong_feature_count(data):
    X, Y = data
    est = CanfisRegressor(2).fit(X, Y)
    with pytest.raises(DataError, match=r"`X` has shape \(5, 3\), expected \(N, 2\)"):
        est.predict(np.zeros((5, 3)))


def test_fit_validates_through_trainer(data):
    X, Y = data
    with pytest.raises(DataError, match="`Y` has shape"):
        CanfisRegressor(2).fit(X, Y[:10])
    with pytest.raises(TypeError):
        CanfisRegressor(2).fit(X, Y, Xval=X)  # type: ignore[call-arg]
