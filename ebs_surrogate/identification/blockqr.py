"""Blocked Householder QR kernels (LAPACK ``dgeqrt`` / ``dgemqrt``) of the one-step fit.

The design matrix ``[M | Y]`` is factorised in row blocks of at most :data:`CHUNK` rows, and the
block ``R`` factors are combined TSQR-style (:mod:`.varpro`).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from ..runtime.canfis import FloatArray

__all__ = ["CHUNK", "NB", "qrt", "apply_qt", "square_r", "r_factor"]

CHUNK = 1 << 16  # rows per block of the blocked (TSQR) factorisations


NB = 32  # block size of LAPACK's dgeqrt (level-3 BLAS even for narrow panels)


def qrt(a: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Householder QR of a Fortran-ordered ``a`` in place (``dgeqrt``): reflectors ``V``, ``T``.

    ``dgeqrf`` falls back to unblocked level-2 code below 128 columns; ``dgeqrt`` stays blocked
    (recursive ``dgeqrt3``), about twice as fast here and insensitive to the BLAS thread count.
    """
    nb = max(1, min(NB, *a.shape))
    v, t, info = sla.lapack.dgeqrt(nb, a, overwrite_a=True)
    if info != 0:  # pragma: no cover - LAPACK argument error
        raise RuntimeError(f"dgeqrt failed with info={info}")
    return v, t


def apply_qt(vt: tuple[FloatArray, FloatArray], c: FloatArray) -> FloatArray:
    """``Q' c`` for the ``Q`` of :func:`qrt` (``dgemqrt``), ``c`` Fortran-ordered, in place."""
    out, info = sla.lapack.dgemqrt(vt[0], vt[1], c, side="L", trans="T", overwrite_c=True)
    if info != 0:  # pragma: no cover - LAPACK argument error
        raise RuntimeError(f"dgemqrt failed with info={info}")
    return out


def square_r(v: FloatArray) -> FloatArray:
    """Upper triangle of the ``dgeqrt`` output, zero-padded to (cols, cols)."""
    cols = v.shape[1]
    r = np.zeros((cols, cols))
    h = min(v.shape)
    r[:h] = np.triu(v[:h])
    return r


def r_factor(a: FloatArray) -> FloatArray:
    """(cols, cols) ``R`` factor of any (rows, cols) matrix (copied to Fortran order)."""
    return square_r(qrt(np.array(a, order="F"))[0])
