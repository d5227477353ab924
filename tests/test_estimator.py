"""Tests of CanfisRegressor as a scikit-learn estimator."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError
from sklearn.model_selection import GridSearchCV, KFold, cross_val_score
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.utils.estimator_checks import parametrize_with_checks

import ebs_surrogate
from ebs_surrogate.errors import DataError
from ebs_surrogate.identification.estimator import (
    EXPECTED_FAILED_CHECKS,
    FIT_CANFIS_PARAMS,
    CanfisRegressor,
)
from ebs_surrogate.identification.training import fit_canfis


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (300, 2))
    Y = np.column_stack([np.sin(2 * X[:, 0]) + X[:, 1] ** 2, X[:, 0] * X[:, 1]])
    return X, Y


# n_mfs=2: scikit-learn's check data sets have up to 10 columns (2**10 rules).
@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::ebs_surrogate.errors.ConvergenceWarning")
@parametrize_with_checks(
    [CanfisRegressor(n_mfs=2)], expected_failed_checks=lambda est: EXPECTED_FAILED_CHECKS
)
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


def test_at_most_five_expected_failures_each_with_reason():
    assert len(EXPECTED_FAILED_CHECKS) <= 5
    assert all(reason.strip() for reason in EXPECTED_FAILED_CHECKS.values())


def test_predict_before_fit_raises_sklearns_not_fitted_error():
    with pytest.raises(NotFittedError, match="not fitted yet"):
        CanfisRegressor().predict(np.zeros((3, 2)))
    assert ebs_surrogate.NotFittedError is NotFittedError


def test_package_exposes_the_estimator_lazily():
    assert ebs_surrogate.CanfisRegressor is CanfisRegressor
    with pytest.raises(AttributeError, match="no attribute `nope`"):
        _ = ebs_surrogate.nope  # type: ignore[attr-defined]


def test_parameters_map_onto_fit_canfis_keywords():
    init = set(inspect.signature(CanfisRegressor.__init__).parameters) - {"self"}
    fit_kw = set(inspect.signature(fit_canfis).parameters)
    assert init == {"n_mfs", "guard_margin", *FIT_CANFIS_PARAMS}  # the guard acts in predict
    assert set(FIT_CANFIS_PARAMS) <= fit_kw
    est = CanfisRegressor(3, max_iter=7, ridge=0.5)
    assert {k: est.get_params()[k] for k in FIT_CANFIS_PARAMS} == {
        "max_iter": 7, "tol": 1e-7, "gtol": 1e-9, "ridge": 0.5, "min_width_fraction": 1e-3,
    }


def test_init_only_stores_and_get_set_params():
    est = CanfisRegressor(3, max_iter=7)
    assert est.get_params() == {"n_mfs": 3, "max_iter": 7, "tol": 1e-7, "gtol": 1e-9,
                                "ridge": "gcv", "min_width_fraction": 1e-3, "guard_margin": 0.5}
    assert est.set_params(n_mfs=(2, 3)) is est and est.n_mfs == (2, 3)
    with pytest.raises(ValueError, match="nmfs"):
        est.set_params(nmfs=2)
    with pytest.raises(TypeError):
        CanfisRegressor(3, maxiter=2)  # type: ignore[call-arg]
    assert not hasattr(est, "params_")
    assert repr(clone(est)) == "CanfisRegressor(max_iter=7, n_mfs=(2, 3))"


def test_fit_predict_score_multi_output(data):
    X, Y = data
    est = CanfisRegressor(3, max_iter=500, tol=1e-6).fit(X, Y)
    assert est.n_features_in_ == 2 and est.n_outputs_ == 2
    assert est.result_.success
    assert est.n_iter_ == est.result_.n_iter >= 1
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
    with pytest.raises(ValueError, match="X has 3 features, but CanfisRegressor is expecting 2"):
        est.predict(np.zeros((5, 3)))


def test_fit_validates_inputs(data):
    X, Y = data
    with pytest.raises(ValueError, match="inconsistent numbers of samples"):
        CanfisRegressor(2).fit(X, Y[:10])
    with pytest.raises(DataError, match="`X_val` and `Y_val` must be given together"):
        CanfisRegressor(2).fit(X, Y, X_val=X)
    with pytest.raises(DataError, match=r"`n_mfs\[1\]` must be an integer >= 1"):
        CanfisRegressor((2, 0)).fit(X, Y)
    with pytest.raises(TypeError):
        CanfisRegressor(2).fit(X, Y, Xval=X)  # type: ignore[call-arg]


@pytest.mark.filterwarnings("ignore::ebs_surrogate.errors.ConvergenceWarning")
def test_pipeline_cross_val_score_and_grid_search_over_n_mfs(data):
    X, Y = data
    y = Y[:, 1]  # x0 * x1
    pipe = make_pipeline(StandardScaler(), CanfisRegressor(2, max_iter=30, tol=1e-5))
    scores = cross_val_score(pipe, X, y, cv=KFold(3, shuffle=True, random_state=0))
    assert scores.shape == (3,) and np.all(scores > 0.9)
    search = GridSearchCV(
        CanfisRegressor(max_iter=30, tol=1e-5), {"n_mfs": [1, 3]}, cv=3
    ).fit(X, y)
    # one MF per input is a single rule, i.e. an affine model: it cannot fit x0 * x1
    assert search.best_params_ == {"n_mfs": 3}
    assert search.cv_results_["mean_test_score"][0] < 0.1
    assert search.best_score_ > 0.95


def test_fewer_samples_than_parameters_gives_minimum_norm_interpolation():
    rng = np.random.default_rng(1)
    X = rng.uniform(0, 2, (12, 2))
    y = np.sin(3 * X[:, 0]) * X[:, 1]
    est = CanfisRegressor(4).fit(X, y)  # 16 rules x 3 terms = 48 consequents, 12 samples
    assert est.result_.status == 5 and est.n_iter_ == 0
    np.testing.assert_allclose(est.predict(X), y, atol=1e-9)
    # ridge: the dual solution equals the primal ridge problem solved independently
    lam = 0.1
    est_r = CanfisRegressor(4, ridge=lam).fit(X, y)
    lo, span = X.min(axis=0), X.max(axis=0) - X.min(axis=0)
    from ebs_surrogate.identification.jacobians import design_matrix

    M = design_matrix(est_r.params_, X)  # same firing as on the scaled inputs
    Ms = design_matrix(est.params_, X)
    np.testing.assert_allclose(M, Ms)
    Xs = (X - lo) / span
    w = M[:, 2::3]  # normalised firing strengths (last column of every rule block)
    Mscaled = np.concatenate([w[:, :, None] * Xs[:, None, :], w[:, :, None]], axis=2)
    Mscaled = Mscaled.reshape(12, -1)
    k = Mscaled.shape[1]
    aug = np.vstack([Mscaled, np.sqrt(lam) * np.eye(k)])
    theta = np.linalg.lstsq(aug, np.concatenate([y, np.zeros(k)]), rcond=None)[0]
    np.testing.assert_allclose(est_r.predict(X), Mscaled @ theta, atol=1e-9)
    assert np.max(np.abs(est_r.predict(X) - y)) > 1e-3  # ridge no longer interpolates


@pytest.mark.parametrize(("d", "n"), [(7, 200), (7, 5000), (10, 200)])
def test_a_partition_too_large_is_refused_before_anything_is_allocated(d: int, n: int):
    """Seven features at the default 4 MFs are 16 384 rules: refused whether the samples are
    fewer than the parameters (the minimum-norm path) or not, never a MemoryError."""
    X = np.random.default_rng(3).uniform(size=(n, d))
    with pytest.raises(DataError, match=r"rules \(at most 4096\)"):
        CanfisRegressor().fit(X, X.sum(axis=1))


def test_underdetermined_fit_refuses_validation_data():
    X = np.random.default_rng(2).uniform(size=(10, 2))
    with pytest.raises(DataError, match="minimum-norm fit has no iterations"):
        CanfisRegressor(4).fit(X, X[:, 0], X_val=X, Y_val=X[:, 0])


def test_same_data_same_model(data):
    X, Y = data
    a = CanfisRegressor(2, max_iter=20, tol=1e-5).fit(X, Y).params_
    b = CanfisRegressor(2, max_iter=20, tol=1e-5).fit(X, Y).params_
    assert np.array_equal(a.consequents, b.consequents)


def test_predict_guard_bounds_a_free_run_built_from_predict_calls():
    """A user's own free run y(k+1) = model([u(k), y(k)]) stays finite with the guard."""
    rng = np.random.default_rng(0)
    u = rng.uniform(-1, 1, 400)
    y = np.zeros(401)
    for k in range(400):
        y[k + 1] = 0.9 * y[k] + 0.2 * u[k]
    X, t = np.column_stack([u, y[:-1]]), y[1:]
    est = CanfisRegressor(2, max_iter=5).fit(X, t)
    # Drive it far outside the training range: the guard bounds inputs and outputs.
    yk, guarded = 0.0, 0
    for _ in range(200):
        yk = float(est.predict(np.array([[50.0, yk]]))[0])
        guarded += est.n_guarded_
    span = t.max() - t.min()
    assert np.isfinite(yk) and t.min() - 0.5 * span - 1e-12 <= yk <= t.max() + 0.5 * span + 1e-12
    assert guarded == 200
    assert est.predict(X[:10]).shape == (10,) and est.n_guarded_ == 0


@pytest.mark.parametrize(("params", "match"), [
    ({"guard_margin": -1.0}, r"`guard_margin` must be a finite number >= 0 or None, got -1\.0"),
    ({"guard_margin": float("nan")}, r"`guard_margin` .* got nan"),
    ({"guard_margin": "abc"}, r"`guard_margin` .* got 'abc'"),
    ({"guard_margin": True}, r"`guard_margin`"),
    ({"n_mfs": 2.5}, r"`n_mfs` must be an integer >= 1 or a sequence .* got 2\.5"),
    ({"n_mfs": "3"}, r"`n_mfs` must be an integer >= 1 or a sequence .* got '3'"),
    ({"n_mfs": [2, 0]}, r"`n_mfs\[1\]` must be an integer >= 1"),
    ({"ridge": "holdout"}, r"`ridge` must be 'gcv' or a finite number >= 0, got 'holdout'"),
    ({"ridge": -1.0}, r"`ridge` must be 'gcv' or a finite number >= 0"),
    ({"max_iter": -1}, r"`max_iter` must be an integer >= 0, got -1"),
    ({"max_iter": "10"}, r"`max_iter` must be an integer >= 0, got '10'"),
    ({"tol": "a"}, r"`tol` must be a finite number >= 0, got 'a'"),
    ({"tol": None}, r"`tol` must be a finite number >= 0, got None"),
    ({"gtol": -1e-9}, r"`gtol` must be a finite number >= 0, got -1e-09"),
    ({"gtol": "a"}, r"`gtol` must be a finite number >= 0, got 'a'"),
    ({"min_width_fraction": 0.0}, r"`min_width_fraction` must be in \(0, 1\), got 0\.0"),
    ({"min_width_fraction": None}, r"`min_width_fraction` must be in \(0, 1\), got None"),
])
@pytest.mark.parametrize("n", [60, 5], ids=["lm-fit", "minimum-norm-fit"])
def test_fit_checks_every_parameter_by_name(params, match, n):
    """Whichever path the sample count takes: a parameter's validity does not depend on it."""
    rng = np.random.default_rng(0)
    X = rng.uniform(size=(n, 2))
    y = X[:, 0] - X[:, 1]
    with pytest.raises(DataError, match=match) as info:
        CanfisRegressor(**{"n_mfs": 2, "max_iter": 2, **params}).fit(X, y)
    assert info.value.argument == next(iter(params))


def test_ridge_docstring_lists_what_fit_allows():
    doc = inspect.getdoc(CanfisRegressor) or ""
    section = doc[doc.index("ridge : "):doc.index("min_width_fraction : ")]
    assert '"gcv"' in section and "finite number >= 0" in section
