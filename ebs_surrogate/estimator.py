"""Scikit-learn style CANFIS regressor, a thin layer over the training module's ``fit_canfis``."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .canfis import CanfisParams, FloatArray, forward
from .errors import DataError, NotFittedError
from .training import Callback, FitResult, fit_canfis

__all__ = ["CanfisRegressor"]

_PARAM_NAMES = ("n_mfs", "max_iter", "tol", "gtol", "ridge", "min_width_fraction")


class CanfisRegressor:
    """CANFIS regressor trained by variable-projection Levenberg-Marquardt.

    Parameters
    ----------
    n_mfs : int or sequence of int
        Gaussian membership functions per input.
    max_iter, tol, gtol, ridge, min_width_fraction
        Passed to :func:`ebs_surrogate.training.fit_canfis`.

    Attributes
    ----------
    params_ : CanfisParams
        Fitted parameters.
    result_ : FitResult
        Training outcome (status, message, histories).
    n_features_in_ : int
    n_outputs_ : int
    """

    def __init__(
        self,
        n_mfs: int | Sequence[int] = 4,
        *,
        max_iter: int = 100,
        tol: float = 1e-7,
        gtol: float = 1e-9,
        ridge: float = 0.0,
        min_width_fraction: float = 1e-3,
    ) -> None:
        self.n_mfs = n_mfs
        self.max_iter = max_iter
        self.tol = tol
        self.gtol = gtol
        self.ridge = ridge
        self.min_width_fraction = min_width_fraction

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """Hyper-parameters as a dict (``deep`` is accepted for sklearn compatibility)."""
        return {name: getattr(self, name) for name in _PARAM_NAMES}

    def set_params(self, **params: Any) -> CanfisRegressor:
        """Set hyper-parameters; unknown names raise ``ValueError``. Returns ``self``."""
        for name, value in params.items():
            if name not in _PARAM_NAMES:
                raise ValueError(
                    f"invalid parameter `{name}` for CanfisRegressor; valid: {list(_PARAM_NAMES)}"
                )
            setattr(self, name, value)
        return self

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"CanfisRegressor({args})"

    def fit(
        self,
        X: Any,
        Y: Any,
        *,
        X_val: Any = None,
        Y_val: Any = None,
        callback: Callback | None = None,
    ) -> CanfisRegressor:
        """Fit the model.

        Parameters
        ----------
        X : array_like, shape (N, d)
        Y : array_like, shape (N,) or (N, m)
            With 1-D ``Y``, :meth:`predict` returns 1-D predictions.
        X_val, Y_val : array_like, optional
            Checking data; the iteration with the best validation RMSE is kept.
        callback : callable, optional
            ``callback(iteration, cost, val_rmse_or_None)``.

        Returns
        -------
        self
        """
        y = np.asarray(Y)
        single = y.ndim == 1
        y2 = y[:, None] if single else y
        yv = None
        if Y_val is not None:
            yv = np.asarray(Y_val, dtype=np.float64)
            if single and yv.ndim == 1:
                yv = yv[:, None]
        result = fit_canfis(
            X,
            y2,
            self.n_mfs,
            max_iter=self.max_iter,
            tol=self.tol,
            gtol=self.gtol,
            ridge=self.ridge,
            X_val=X_val,
            Y_val=yv,
            min_width_fraction=self.min_width_fraction,
            callback=callback,
        )
        self.result_: FitResult = result
        self.params_: CanfisParams = result.params
        self.n_features_in_: int = result.params.n_inputs
        self.n_outputs_: int = result.params.n_outputs
        self._single_output = single
        return self

    def _check_fitted(self) -> CanfisParams:
        params = getattr(self, "params_", None)
        if params is None:
            raise NotFittedError(
                "this CanfisRegressor is not fitted yet; call `fit(X, Y)` before `predict`"
            )
        return params

    def predict(self, X: Any) -> FloatArray:
        """Predict outputs.

        Parameters
        ----------
        X : array_like, shape (N, d)

        Returns
        -------
        ndarray, shape (N,) if fitted on 1-D ``Y``, else (N, m)
        """
        params = self._check_fitted()
        Xa = np.asarray(X, dtype=np.float64)
        if Xa.ndim != 2 or Xa.shape[1] != self.n_features_in_:
            raise DataError(
                f"`X` has shape {Xa.shape}, expected (N, {self.n_features_in_}) "
                f"(the model was fitted on {self.n_features_in_} features)"
            )
        if not np.all(np.isfinite(Xa)):
            row, col = (int(v) for v in np.argwhere(~np.isfinite(Xa))[0])
            raise DataError(f"`X` contains NaN or inf at row {row}, column {col}")
        out = forward(params, Xa)
        return out[:, 0] if self._single_output else out

    def score(self, X: Any, Y: Any) -> float:
        """Coefficient of determination R^2, uniformly averaged over outputs (as sklearn).

        ``R^2 = 1 - sum (y - yhat)^2 / sum (y - mean y)^2`` per output; a constant output scores
        1.0 if predicted exactly, else 0.0.
        """
        pred = self.predict(X)
        y = np.asarray(Y, dtype=np.float64)
        if y.shape != pred.shape:
            raise DataError(f"`Y` has shape {y.shape}, expected {pred.shape}")
        y2 = y.reshape(len(y), -1)
        p2 = pred.reshape(len(pred), -1)
        ss_res = np.sum((y2 - p2) ** 2, axis=0)
        ss_tot = np.sum((y2 - y2.mean(axis=0)) ** 2, axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            r2 = np.where(ss_tot > 0, 1.0 - ss_res / ss_tot, np.where(ss_res == 0, 1.0, 0.0))
        return float(np.mean(r2))
