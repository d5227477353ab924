"""The grid partition of the regressor space: the initial grid and the width floor.

Training starts from a ``genfis1``-style grid (:func:`initial_premises`) and moves every
Gaussian membership function (MF) by Levenberg-Marquardt.  After every trial step of both fits
(prediction and simulation focus) :func:`project_premises` keeps each log-width at or above a
floor relative to the training range, so that no MF shrinks onto a few samples.
"""

from __future__ import annotations

import math

import numpy as np

from ..runtime.canfis import FloatArray, Premises

__all__ = ["initial_premises", "project_premises"]

_N1_SIGMA = 2.0  # width (in input ranges) of the single MF when n_i = 1


def initial_premises(n_mfs: tuple[int, ...], lo: FloatArray, hi: FloatArray) -> Premises:
    """``genfis1``-style grid: centres evenly spread over ``[lo_i, hi_i]``, neighbours cross at 0.5.

    ``sigma = spacing / (2 sqrt(2 ln 2))``; with a single MF the centre is mid-range and
    ``sigma = 2 (hi - lo)`` (the MF is then irrelevant: it cancels in the normalisation).

    Parameters
    ----------
    n_mfs : tuple of int, length d
    lo, hi : ndarray, shape (d,)
        Input ranges.
    """
    centers, widths = [], []
    for n, a, b in zip(n_mfs, lo, hi, strict=True):
        if n == 1:
            centers.append(np.array([0.5 * (a + b)]))
            widths.append(np.array([math.log(_N1_SIGMA * (b - a))]))
        else:
            centers.append(np.linspace(a, b, n))
            sigma = (b - a) / (n - 1) / (2.0 * math.sqrt(2.0 * math.log(2.0)))
            widths.append(np.full(n, math.log(sigma)))
    return Premises(tuple(n_mfs), tuple(centers), tuple(widths))


def project_premises(v: FloatArray, n_mfs: tuple[int, ...], lw_min: float) -> FloatArray:
    """A copy of the scaled premise vector ``v`` with every log-width at least ``lw_min``.

    Parameters
    ----------
    v : ndarray of shape (2 sum(n_mfs),)
        All centres, then all log-widths, on [0, 1]-scaled regressors.
    n_mfs : tuple of int
    lw_min : float
        Floor of the log-widths.
    """
    out = np.array(v, dtype=float)
    n_tot = sum(n_mfs)
    np.maximum(out[n_tot:], lw_min, out=out[n_tot:])
    return out
