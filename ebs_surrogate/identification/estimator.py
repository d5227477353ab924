"""CANFIS as a scikit-learn regressor, a thin layer over the training module's ``fit_canfis``.

:class:`CanfisRegressor` is a :class:`sklearn.base.BaseEstimator` with
:class:`sklearn.base.RegressorMixin`, so it works in :class:`~sklearn.pipeline.Pipeline`,
:func:`~sklearn.model_selection.cross_val_score` and
:class:`~sklearn.model_selection.GridSearchCV` (e.g. over ``n_mfs``). scikit-learn is imported
here only, so ``import ebs_surrogate`` and the command line stay fast (the package exposes this
class lazily).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils import check_array
from sklearn.utils.validation import check_is_fitted, validate_data
from threadpoolctl import threadpool_limits

from ..errors import DataError
from ..runtime.canfis import (
    CanfisParams,
    FloatArray,
    forward,
)
from ..runtime.narx import GUARD_MARGIN
from .fitchecks import check_n_mfs, check_options, check_size, is_number_at_least_0
from .jacobians import (
    design_matrix,
    premise_vector,
    premises_from_vector,
)
from .training import Callback, FitResult, fit_canfis, initial_premises
from .varpro import to_original

__all__ = ["CanfisRegressor", "EXPECTED_FAILED_CHECKS", "FIT_CANFIS_PARAMS", "PREDICT_BLOCK_BYTES"]

#: Constructor parameters passed unchanged, under the same name, to
#: :func:`ebs_surrogate.identification.training.fit_canfis` (``n_mfs`` is passed positionally).
#: A new training option becomes an estimator parameter by adding it to ``__init__`` and to
#: this tuple.
FIT_CANFIS_PARAMS: tuple[str, ...] = ("max_iter", "tol", "gtol", "ridge", "min_width_fraction")

#: Checks of :func:`sklearn.utils.estimator_checks.check_estimator` that are expected to fail,
#: with the reason (pass as ``expected_failed_checks``). See the class docstring.
EXPECTED_FAILED_CHECKS: dict[str, str] = {}

#: Working memory of one block of rows in :meth:`CanfisRegressor.predict`, in bytes.
PREDICT_BLOCK_BYTES = 16 * 1024**2


class CanfisRegressor(RegressorMixin, BaseEstimator):
    """CANFIS (multi-output ANFIS) regressor trained by variable-projection Levenberg-Marquardt.

    A first-order Takagi-Sugeno fuzzy model on a grid partition: ``n_mfs[i]`` Gaussian
    membership functions on input ``i``, one rule per combination (``prod(n_mfs)`` rules), and
    per rule and output an affine consequent. See :mod:`ebs_surrogate.identification.training`.

    Parameters
    ----------
    n_mfs : int or sequence of int
        Gaussian membership functions per input: one integer >= 1 for every input, or a
        sequence of one integer >= 1 per input column.  The number of rules grows as the
        product, so keep it small with many inputs.
    max_iter : int
        Maximum number of Levenberg-Marquardt iterations (>= 0).
    tol : float
        Stop when an accepted step reduces the cost by less than ``tol`` (relative; finite,
        >= 0).
    gtol : float
        Stop when the cosine gradient test falls below ``gtol`` (finite, >= 0).
    ridge : float or "gcv"
        Shrinkage of every rule's consequents towards the linear model of the same inputs
        (:func:`~ebs_surrogate.identification.training.fit_canfis`): ``"gcv"`` (default)
        chooses it by generalised cross-validation, a finite number >= 0 fixes it (``0`` is
        plain least squares).  (``fit_canfis``'s ``"holdout"`` needs records, which an
        estimator does not have.)
    min_width_fraction : float
        Lower bound of each membership-function width, as a fraction of the input's range
        (in (0, 1)).
    guard_margin : float or None
        A finite number >= 0: :meth:`predict` bounds every input to its training range widened
        by this many spans and every output likewise (the free-run guard of
        :mod:`ebs_surrogate.runtime.narx`, so that a free run a user builds from ``predict``
        calls cannot run away); ``None`` turns it off.

    Numbers may be numpy scalars (``np.float32(0.1)``, ``np.int64(50)``), not booleans.  All
    parameters are checked by :meth:`fit` (the scikit-learn convention; ``__init__`` and
    ``set_params`` only store them), also those the minimum-norm fit (Notes) does not use, so
    that a value's validity does not depend on the number of samples: a value of the wrong
    type or outside its range raises a :class:`~ebs_surrogate.errors.DataError` (a
    ``ValueError``) naming the parameter (its ``argument``), what it allows and the value.

    Attributes
    ----------
    params_ : CanfisParams
        Fitted parameters, in the units of ``X``.
    result_ : FitResult
        Training outcome (status, message, cost and validation histories).
    n_iter_ : int
        Levenberg-Marquardt iterations performed (0 on the minimum-norm path, see Notes).
    x_range_, y_range_ : tuple of ndarray
        Training ranges of the inputs and outputs (the guard's reference).
    n_guarded_ : int
        Samples of the last :meth:`predict` call where the guard changed a value.
    n_features_in_ : int
        Number of input columns seen in :meth:`fit`.
    feature_names_in_ : ndarray of str
        Column names, when ``X`` was a data frame with string column names.
    n_outputs_ : int
        Number of outputs.

    Notes
    -----
    With fewer samples than parameters (``len(X) < prod(n_mfs) (d + 1)`` or
    ``len(X) m`` below the parameter count) the Levenberg-Marquardt problem is
    underdetermined. The estimator then keeps the membership functions at their initial
    grid (centres spread evenly over each input's range, neighbours crossing at 0.5) and
    solves the consequents in closed form: the minimum-norm least-squares solution, or with
    ``ridge > 0`` the ridge solution, both in the [0, 1]-scaled inputs. ``result_.status``
    is then 5 and ``n_iter_`` is 0.

    The estimator is a static map of regressor rows: for a NARX model each row of ``X``
    already holds its lagged inputs and measured past outputs (series-parallel), so the
    order of the rows matters to neither :meth:`fit` nor :meth:`predict`, and the free run
    is the caller's loop of :meth:`predict` calls (bounded by the guard).  Hence:

    * :meth:`score` is scikit-learn's R^2 of :meth:`predict` on the rows given, i.e. for
      NARX regressors the *one-step-ahead* R^2, not the free-run fit that ``train`` and
      ``evaluate`` report (which is usually lower); with several outputs it is the plain
      mean of the outputs' R^2 (``multioutput="uniform_average"``).
    * To score a NARX model, split with :class:`~sklearn.model_selection.TimeSeriesSplit`
      (or by record): neighbouring rows share lagged values, so shuffled folds score on rows
      almost seen in training.
    * The fit has no randomness (the initial grid is fixed), hence no ``random_state``: the
      same data and parameters give the identical model.  There is no ``warm_start`` or
      ``partial_fit``.
    * A fitted estimator pickles (``pickle``, ``joblib``, ``GridSearchCV(n_jobs=...)``) for
      use in memory; unpickle only what you pickled yourself.  The package's model files are
      versioned JSON (:mod:`ebs_surrogate.identification.modelfile`), never pickle.
    * :meth:`predict` works through ``X`` in blocks of rows (:data:`PREDICT_BLOCK_BYTES`),
      so a long record needs no more memory than its inputs and outputs.

    Every check of :func:`sklearn.utils.estimator_checks.check_estimator` passes with
    ``n_mfs=2`` (``check_array_api_input`` is skipped by scikit-learn unless
    ``SCIPY_ARRAY_API=1``; the estimator computes in numpy only), none is skipped by a tag and
    :data:`EXPECTED_FAILED_CHECKS` is empty (the row-order checks pass because of the static
    map above).  With the default ``n_mfs=4``
    eight fail, as the parameters say they must: seven give 4 MFs to each of 10 columns
    (4^10 rules, refused) and on the 150 samples of 4 columns of
    ``check_non_transformer_estimators_n_iter`` (256 rules) the fit is the minimum-norm one,
    with ``n_iter_ = 0``.
    """

    def __init__(
        self,
        n_mfs: int | Sequence[int] = 4,
        *,
        max_iter: int = 100,
        tol: float = 1e-7,
        gtol: float = 1e-9,
        ridge: float | str = "gcv",
        min_width_fraction: float = 1e-3,
        guard_margin: float | None = GUARD_MARGIN,
    ) -> None:
        self.n_mfs = n_mfs
        self.max_iter = max_iter
        self.tol = tol
        self.gtol = gtol
        self.ridge = ridge
        self.min_width_fraction = min_width_fraction
        self.guard_margin = guard_margin

    def __sklearn_tags__(self) -> Any:
        """scikit-learn tags: a regressor with one or several outputs, dense finite input."""
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        tags.target_tags.single_output = True
        return tags

    def _check_params(self, d: int) -> None:
        """Refuse a constructor parameter outside what the class docstring allows.

        Raises
        ------
        DataError
            Naming the parameter, what it allows and the value given.
        """
        n_mfs = self.n_mfs
        if isinstance(n_mfs, bool) or not (
            isinstance(n_mfs, int | np.integer)
            or (isinstance(n_mfs, Sequence | np.ndarray) and not isinstance(n_mfs, str | bytes))
        ):
            raise DataError(f"`n_mfs` must be an integer >= 1 or a sequence of one integer >= 1 "
                            f"per input column, got {n_mfs!r}", argument="n_mfs")
        check_n_mfs(n_mfs, d)
        # Every option, also where the minimum-norm fit does not use it: whether a value is
        # allowed must not depend on the number of samples (one fold of a search may have few).
        check_options(**self._fit_canfis_kwargs(), ridge_words=("gcv",))
        margin = self.guard_margin
        if margin is not None and not is_number_at_least_0(margin):
            raise DataError(f"`guard_margin` must be a finite number >= 0 or None, got "
                            f"{margin!r}", argument="guard_margin")

    def _fit_canfis_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :func:`fit_canfis` taken from the constructor parameters."""
        return {name: getattr(self, name) for name in FIT_CANFIS_PARAMS}

    def fit(
        self,
        X: Any,
        y: Any,
        *,
        X_val: Any = None,
        Y_val: Any = None,
        callback: Callback | None = None,
    ) -> CanfisRegressor:
        """Fit the model.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)
        y : array_like, shape (n_samples,) or (n_samples, n_outputs)
            Numeric (booleans and integers are regressed as floats).  With 1-D ``y``,
            :meth:`predict` returns 1-D predictions.
        X_val, Y_val : array_like, optional
            Checking data; the iteration with the best validation RMSE is kept.  A data frame
            ``X_val`` must have the columns of a data frame ``X``, in the same order.
        callback : callable, optional
            ``callback(iteration, cost, val_rmse_or_None)`` after each iteration.

        Returns
        -------
        CanfisRegressor
            ``self``, fitted.

        Raises
        ------
        ValueError
            Invalid data or parameters (:class:`~ebs_surrogate.errors.DataError` names the
            argument at fault).
        """
        Xa, ya = validate_data(
            self, X, y, multi_output=True, y_numeric=True, dtype=np.float64,
            ensure_min_samples=2,
        )
        if ya.dtype.kind not in "biuf":  # y_numeric converts object arrays only
            raise DataError(f"`y` must be numeric, got an array of dtype {ya.dtype}",
                            argument="y")
        ya = ya.astype(np.float64, copy=False)  # booleans and integers are regressed as floats
        self._check_params(Xa.shape[1])
        single = ya.ndim == 1
        y2 = ya[:, None] if single else ya
        xv = yv = None
        if X_val is not None or Y_val is not None:
            if X_val is None or Y_val is None:
                raise DataError("`X_val` and `Y_val` must be given together")
            _check_val_columns(X_val, getattr(self, "feature_names_in_", None))
            xv = check_array(X_val, dtype=np.float64, input_name="X_val")
            yv = check_array(Y_val, dtype=np.float64, ensure_2d=False, input_name="Y_val")
            yv = yv[:, None] if yv.ndim == 1 else yv
        kwargs = self._fit_canfis_kwargs()
        if _underdetermined(self.n_mfs, Xa.shape[1], y2.shape):
            # fit_canfis checks its own size; this path must not allocate beyond it either.
            check_size(check_n_mfs(self.n_mfs, Xa.shape[1]), Xa.shape[1], y2.shape[1],
                       Xa.shape[0], min_norm=True)
            if xv is not None:
                raise DataError(
                    f"`X` has {Xa.shape[0]} samples, fewer than the model's parameters: "
                    "the minimum-norm fit has no iterations to choose from `X_val`"
                )
            # GCV needs residual degrees of freedom; the minimum-norm solution is the
            # regularised answer of an underdetermined problem.
            ridge = 0.0 if kwargs["ridge"] == "gcv" else kwargs["ridge"]
            result = _fit_min_norm(
                Xa, y2, self.n_mfs, ridge=ridge,
                min_width_fraction=kwargs["min_width_fraction"],
            )
        else:
            result = fit_canfis(
                Xa, y2, self.n_mfs, X_val=xv, Y_val=yv, callback=callback, **kwargs
            )
        self.result_: FitResult = result
        self.params_: CanfisParams = result.params
        self.n_outputs_: int = result.params.n_outputs
        self.n_iter_: int = result.n_iter
        self.x_range_ = (Xa.min(axis=0), Xa.max(axis=0))
        self.y_range_ = (y2.min(axis=0), y2.max(axis=0))
        self.n_guarded_ = 0
        self._y_1d = single
        return self

    def predict(self, X: Any) -> FloatArray:
        """Predict outputs.

        Parameters
        ----------
        X : array_like, shape (n_samples, n_features)

        Returns
        -------
        ndarray, shape (n_samples,) if fitted on 1-D ``y``, else (n_samples, n_outputs)

        Raises
        ------
        sklearn.exceptions.NotFittedError
            Before :meth:`fit`.
        """
        check_is_fitted(self, "params_")
        Xa = validate_data(self, X, reset=False, dtype=np.float64)
        hit = np.zeros(Xa.shape[0], dtype=bool)
        margin = self.guard_margin
        if margin is not None:  # the free-run guard of ebs_surrogate.runtime.narx, for a static map
            (xlo, xhi), (ylo, yhi) = self.x_range_, self.y_range_
            xg = np.clip(Xa, xlo - margin * (xhi - xlo), xhi + margin * (xhi - xlo))
            hit = np.any(xg != Xa, axis=1)
            out = _forward_in_blocks(self.params_, xg)
            og = np.clip(out, ylo - margin * (yhi - ylo), yhi + margin * (yhi - ylo))
            hit |= np.any(og != out, axis=1)
            out = og
        else:
            out = _forward_in_blocks(self.params_, Xa)
        self.n_guarded_ = int(hit.sum())
        return out[:, 0] if self._y_1d else out


def _forward_in_blocks(params: CanfisParams, X: FloatArray) -> FloatArray:
    """:func:`forward` of blocks of rows: its firing strengths and rule outputs are
    ``N x rules x (outputs + 2)`` doubles, which for a long record would not fit in memory;
    a block's are about :data:`PREDICT_BLOCK_BYTES`. Every row's arithmetic is unchanged."""
    rows = max(1, PREDICT_BLOCK_BYTES // (8 * params.n_rules * (params.n_outputs + 2)))
    out = np.empty((X.shape[0], params.n_outputs))
    for start in range(0, X.shape[0], rows):
        out[start:start + rows] = forward(params, X[start:start + rows])
    return out


def _check_val_columns(X_val: Any, names: Any) -> None:
    """Refuse a data frame ``X_val`` whose columns are not those ``X`` had (``names``, the
    ``feature_names_in_`` of this fit): its rows would be read in another column order."""
    cols = getattr(X_val, "columns", None)
    if names is None or cols is None or list(cols) == list(names):
        return
    raise DataError(f"`X_val` has the columns {list(cols)!r}, `X` had {list(names)!r}",
                    argument="X_val")


def _underdetermined(n_mfs: int | Sequence[int], d: int, y_shape: tuple[int, ...]) -> bool:
    """True when ``fit_canfis`` would have fewer samples than parameters to fit."""
    nm = check_n_mfs(n_mfs, d)
    n, m = y_shape
    rules = math.prod(nm)
    n_par = rules * (d + 1) * m + 2 * sum(nm)
    return n * m < n_par or n < rules * (d + 1)


def _fit_min_norm(
    X: FloatArray,
    Y: FloatArray,
    n_mfs: int | Sequence[int],
    *,
    ridge: float,
    min_width_fraction: float,
) -> FitResult:
    """Consequents in closed form on the initial grid of membership functions.

    Minimum-norm least squares (``ridge = 0``) or ridge regression in the dual form
    ``theta = M' (M M' + ridge I)^-1 Y`` (an ``N x N`` system, ``N`` below the number of
    consequents), with the inputs scaled to [0, 1] as in :func:`fit_canfis`.
    """
    n, d = X.shape
    nm = check_n_mfs(n_mfs, d)  # the options are checked by CanfisRegressor._check_params
    lo = X.min(axis=0)
    span = X.max(axis=0) - lo
    const = np.flatnonzero(~(span > 0))
    if const.size:
        i = int(const[0])
        raise DataError(
            f"`X` column {i} is constant (value {float(X[0, i])!r}); "
            "drop it, it cannot be partitioned by membership functions"
        )
    Xs = (X - lo) / span
    prem = initial_premises(nm, np.zeros(d), np.ones(d))
    v = premise_vector(prem)
    n_tot = sum(nm)
    v[n_tot:] = np.maximum(v[n_tot:], math.log(min_width_fraction))  # as fit_canfis does
    M = design_matrix(premises_from_vector(nm, v), Xs)
    with threadpool_limits(limits=1, user_api="blas"):
        if ridge > 0:
            theta = M.T @ np.linalg.solve(M @ M.T + ridge * np.eye(n), Y)
        else:
            theta = np.linalg.lstsq(M, Y, rcond=None)[0]
    params = to_original(nm, v, theta, lo, span)
    r = Y - forward(params, X)
    cost = 0.5 * float(np.sum(r * r))
    return FitResult(
        params=params,
        success=True,
        status=5,
        message="fewer samples than parameters: minimum-norm consequents on the initial grid",
        n_iter=0,
        cost_history=[cost],
    )
