"""CanfisRegressor used as a data scientist uses a scikit-learn estimator: numpy scalars as
parameters, any numeric ``y``, data frames, long inputs to ``predict``, and ``score``."""

from __future__ import annotations

import pickle
import tracemalloc

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.metrics import r2_score
from sklearn.model_selection import TimeSeriesSplit, cross_val_score

from ebs_surrogate.errors import DataError
from ebs_surrogate.identification.estimator import PREDICT_BLOCK_BYTES, CanfisRegressor
from ebs_surrogate.runtime.canfis import forward

pytestmark = pytest.mark.filterwarnings("ignore::ebs_surrogate.errors.ConvergenceWarning")


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (200, 2))
    return X, X[:, 0] * X[:, 1]


@pytest.mark.parametrize(("name", "value"), [
    ("guard_margin", np.float32(0.25)),
    ("ridge", np.float32(0.125)),
    ("tol", np.float32(1e-5)),
    ("max_iter", np.int64(5)),
])
def test_numpy_scalar_parameters_fit_as_the_python_numbers(data, name, value):
    """``np.float32`` / ``np.int64`` values (from ``np.linspace`` grids, a config array) are
    numbers >= 0: they fit the model the equal Python number fits."""
    X, y = data
    base = {"n_mfs": 2, "max_iter": 5}
    a = CanfisRegressor(**{**base, name: value}).fit(X, y)
    b = CanfisRegressor(**{**base, name: value.item()}).fit(X, y)
    assert np.array_equal(a.predict(X * 3), b.predict(X * 3))


def test_boolean_and_integer_targets_are_regressed_as_floats(data):
    X, y = data
    est = CanfisRegressor(2, max_iter=5).fit(X, y > 0)
    pred = est.predict(X * 3)  # beyond the training range: the guard bounds the output
    assert pred.dtype == np.float64 and np.all((pred >= -0.5) & (pred <= 1.5))
    assert est.y_range_[0].dtype == np.float64
    est_i = CanfisRegressor(2, max_iter=5).fit(X, (y > 0).astype(np.int8))
    np.testing.assert_array_equal(est_i.predict(X), est.predict(X))


def test_a_text_target_is_refused_naming_y(data):
    X, _ = data
    with pytest.raises(DataError, match=r"`y` must be numeric") as info:
        CanfisRegressor(2).fit(X, np.array(["a", "b"] * 100))
    assert info.value.argument == "y"


def test_validation_frame_with_other_columns_than_fit_is_refused(data):
    pd = pytest.importorskip("pandas")
    X, y = data
    df = pd.DataFrame(X, columns=["u", "p_lag1"])
    est = CanfisRegressor(2, max_iter=3).fit(df, y, X_val=df[:50], Y_val=y[:50])
    assert list(est.feature_names_in_) == ["u", "p_lag1"]
    with pytest.raises(DataError, match=r"`X_val` has the columns \['p_lag1', 'u'\], "
                                        r"`X` had \['u', 'p_lag1'\]") as info:
        CanfisRegressor(2, max_iter=3).fit(df, y, X_val=df[["p_lag1", "u"]][:50], Y_val=y[:50])
    assert info.value.argument == "X_val"


def test_predict_of_a_long_input_works_in_blocks_of_rows():
    """The rule outputs of all rows at once would be N x rules x outputs doubles (410 MB for
    this model and 100 000 rows); ``predict`` holds a bounded block, with identical results."""
    rng = np.random.default_rng(4)
    X = rng.uniform(size=(300, 3))
    Y = np.column_stack([np.sin(3 * X[:, 0]) * X[:, 1], X[:, 2] ** 2])
    est = CanfisRegressor((8, 8, 4), guard_margin=None).fit(X, Y)  # 256 rules, minimum norm
    Xl = rng.uniform(size=(100_000, 3))
    rows = PREDICT_BLOCK_BYTES // (8 * 256 * 4)
    assert rows < 5000  # the comparison below spans a block boundary
    np.testing.assert_array_equal(est.predict(Xl[:5000]), forward(est.params_, Xl[:5000]))
    tracemalloc.start()
    try:
        out = est.predict(Xl)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert out.shape == (100_000, 2)
    assert peak < 4 * PREDICT_BLOCK_BYTES  # the output is 1.6 MB; all rows at once take 600 MB


def test_score_is_the_one_step_r2_averaged_over_outputs(data):
    """``score`` is R^2 of ``predict`` on the rows given: with NARX regressors holding measured
    past outputs, the one-step-ahead R^2, each output weighted alike."""
    X, y = data
    Y = np.column_stack([y, 10 * X[:, 0] - X[:, 1]])
    est = CanfisRegressor(1, max_iter=5).fit(X, Y)  # one rule, an affine map: x0 x1 is missed
    pred = est.predict(X)
    assert est.score(X, Y) == pytest.approx(r2_score(Y, pred, multioutput="uniform_average"))
    assert est.score(X, Y) < 0.6 < r2_score(Y, pred, multioutput="variance_weighted")


def test_time_series_split_pickle_and_clone_as_the_readme_shows(data):
    X, y = data
    scores = cross_val_score(CanfisRegressor(2, max_iter=20), X, y, cv=TimeSeriesSplit(4))
    assert scores.shape == (4,) and np.all(scores > 0.99)
    est = CanfisRegressor(2, max_iter=20).fit(X, y)
    again = pickle.loads(pickle.dumps(est))
    np.testing.assert_array_equal(again.predict(X * 2), est.predict(X * 2))
    assert again.n_guarded_ == est.n_guarded_ > 0
    np.testing.assert_array_equal(clone(est).fit(X, y).predict(X), est.predict(X))
