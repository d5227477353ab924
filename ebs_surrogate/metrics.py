"""Fit measures of a prediction against data, shared by identification and fidelity.

:func:`fit_percent`, :func:`rmse`, :func:`nrmse` and :func:`max_abs_error` work per column on
arrays of shape ``(n_samples,)`` or ``(n_samples, n_outputs)``.  The closed loop's step and
tracking metrics are in :mod:`ebs_surrogate.closedloop.metrics`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import DataError

__all__ = [
    "fit_percent",
    "rmse",
    "nrmse",
    "max_abs_error",
]


def _pair(y: Any, yhat: Any) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(y, dtype=float)
    b = np.asarray(yhat, dtype=float)
    if a.shape != b.shape:
        raise DataError(f"`yhat` has shape {b.shape}, expected {a.shape} (the shape of `y`)")
    if a.ndim not in (1, 2) or a.shape[0] == 0:
        raise DataError(f"`y` has shape {a.shape}, expected (n_samples,) or (n_samples, n_outputs)")
    return a, b


def fit_percent(y: Any, yhat: Any) -> np.ndarray | float:
    """Normalised fit ``100 (1 - ||y - yhat|| / ||y - mean(y)||)`` per column, in percent.

    Parameters
    ----------
    y, yhat : array_like of shape (n_samples,) or (n_samples, n_outputs)
        Measured and predicted signals.

    Returns
    -------
    float or ndarray of shape (n_outputs,)
        100 is a perfect fit, 0 is no better than the mean, negative is worse.  A constant ``y``
        gives ``-inf`` unless ``yhat`` equals it exactly (then 100).
    """
    a, b = _pair(y, yhat)
    num = np.linalg.norm(a - b, axis=0)
    den = np.linalg.norm(a - a.mean(axis=0), axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        fit = 100.0 * (1.0 - num / den)
    fit = np.where(num == 0.0, 100.0, fit)
    return float(fit) if a.ndim == 1 else fit


def rmse(y: Any, yhat: Any) -> np.ndarray | float:
    """Root-mean-square error per column, in the unit of ``y``."""
    a, b = _pair(y, yhat)
    out = np.sqrt(np.mean((a - b) ** 2, axis=0))
    return float(out) if a.ndim == 1 else out


def nrmse(y: Any, yhat: Any) -> np.ndarray | float:
    """RMSE divided by the range ``max(y) - min(y)`` per column (dimensionless).

    A constant column gives ``inf`` (or 0 if the error is zero).
    """
    a, b = _pair(y, yhat)
    err = np.sqrt(np.mean((a - b) ** 2, axis=0))
    span = a.max(axis=0) - a.min(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(err == 0.0, 0.0, err / span)
    return float(out) if a.ndim == 1 else out


def max_abs_error(y: Any, yhat: Any) -> np.ndarray | float:
    """Largest absolute error per column, in the unit of ``y``."""
    a, b = _pair(y, yhat)
    out = np.max(np.abs(a - b), axis=0)
    return float(out) if a.ndim == 1 else out
