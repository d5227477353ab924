"""Design matrices and Jacobians of the CANFIS map (training only: not shipped in an FMU).

The runtime that ships (:mod:`ebs_surrogate.runtime.canfis`) evaluates a model; what training
needs on top -- the consequent design matrix, the output Jacobian with respect to the premises
(analytic, checked against finite differences in ``tests/test_canfis.py``), their
samples-on-the-fast-axis variants for the blocked QR of :mod:`.training`, and the flat premise
vector Levenberg-Marquardt works on -- is here.
"""

from __future__ import annotations

import numpy as np

from ..runtime.canfis import (
    CanfisParams,
    FloatArray,
    HasPremises,
    Premises,
    _check_x,
    _rule_mf_indicator,
    _rule_outputs,
    normalized_firing,
)

__all__ = [
    "design_matrix",
    "design_and_output_jacobian",
    "output_jacobian",
    "premise_vector",
    "premises_from_vector",
]


def design_matrix(prem: HasPremises, X: FloatArray) -> FloatArray:
    """Design matrix ``M`` of the consequent least-squares problem (paper eq. 5-6).

    ``M[n, r (d + 1) + k] = wbar_r(x_n) * [x_n, 1]_k``, so that ``forward = M @ theta`` with
    ``theta = consequents.reshape(R (d + 1), m)``.

    Parameters
    ----------
    prem : Premises or CanfisParams
    X : ndarray, shape (N, d)

    Returns
    -------
    ndarray, shape (N, R (d + 1))
    """
    X = _check_x(prem, X)
    w = normalized_firing(prem, X)
    n, d = X.shape
    m = np.empty((n, w.shape[1], d + 1))
    np.multiply(w[:, :, None], X[:, None, :], out=m[:, :, :d])
    m[:, :, d] = w
    return m.reshape(n, -1)


def design_and_output_jacobian(
    params: CanfisParams, X: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Design matrix and output Jacobian in one pass (shared firing strengths).

    Returns
    -------
    M : ndarray, shape (N, R (d + 1))
        As :func:`design_matrix`.
    J : ndarray, shape (N, m, P)
        As :func:`output_jacobian`.
    """
    X = _check_x(params, X)
    n, d = X.shape
    w = normalized_firing(params, X)
    mm = np.empty((n, w.shape[1], d + 1))
    np.multiply(w[:, :, None], X[:, None, :], out=mm[:, :, :d])
    mm[:, :, d] = w
    return mm.reshape(n, -1), _output_jacobian(params, X, w)


def _output_jacobian(params: CanfisParams, X: FloatArray, w: FloatArray) -> FloatArray:
    n = X.shape[0]
    m, r = params.n_outputs, params.n_rules
    sel = _rule_mf_indicator(params.n_mfs)
    n_tot = sel.shape[1]
    wc = _rule_outputs(params, X)
    wc *= w[:, None, :]  # (N, m, R)
    out = wc.sum(axis=2)  # (N, m)
    s_ik = (wc.reshape(n * m, r) @ sel).reshape(n, m, n_tot)
    s_ik -= out[:, :, None] * (w @ sel)[:, None, :]  # bracket, (N, m, sum n_i)
    idx = np.repeat(np.arange(len(params.n_mfs)), params.n_mfs)
    inv_s = np.exp(-np.concatenate(params.log_widths))
    z = (X[:, idx] - np.concatenate(params.centers)) * inv_s  # (N, sum n_i)
    jac = np.empty((n, m, 2 * n_tot))
    np.multiply(s_ik, (z * inv_s)[:, None, :], out=jac[:, :, :n_tot])
    np.multiply(s_ik, (z * z)[:, None, :], out=jac[:, :, n_tot:])
    return jac


def output_jacobian(params: CanfisParams, X: FloatArray) -> FloatArray:
    """Analytic Jacobian of the outputs w.r.t. the antecedent vector, consequents fixed.

    With ``g`` the derivative of ``log mu_ik(x_i)`` w.r.t. the parameter (``(x_i - c_ik) / s^2``
    for a centre, ``((x_i - c_ik) / s)^2`` for a log-width) and ``Wbar_ik`` the total normalised
    firing of the rules using MF ``(i, k)``::

        d wbar_r / dv = wbar_r g ([k_i(r) = k] - Wbar_ik)
        d O_j / dv   = g (S_ikj - Wbar_ik O_j),   S_ikj = sum_{r: k_i(r) = k} wbar_r C_rj

    This equals ``(dM/dv) theta``, the quantity variable projection needs.

    Parameters
    ----------
    params : CanfisParams
    X : ndarray, shape (N, d)

    Returns
    -------
    ndarray, shape (N, m, P)
        ``P = 2 sum(n_i)``; columns ordered as :func:`premise_vector`.
    """
    X = _check_x(params, X)
    return _output_jacobian(params, X, normalized_firing(params, X))


def _firing_t(prem: HasPremises, xt: FloatArray) -> FloatArray:
    """Normalised firing in column-major layout: ``xt`` (d, N) -> ``wbar'`` (R, N).

    The same log-sum-exp as :func:`normalized_firing`, with the samples on the fast axis so that
    the trainer can fill LAPACK's column-major buffers without transposing copies.
    """
    def log_mu(i: int) -> FloatArray:
        z = (xt[i] - prem.centers[i][:, None]) * np.exp(-prem.log_widths[i])[:, None]
        return -0.5 * z * z  # (n_i, N)

    acc = log_mu(0)
    for i in range(1, xt.shape[0]):
        acc = (acc[:, None, :] + log_mu(i)[None, :, :]).reshape(-1, xt.shape[1])
    acc -= acc.max(axis=0)
    np.exp(acc, out=acc)
    acc /= acc.sum(axis=0)
    return acc


def _design_t(wt: FloatArray, xt: FloatArray, out: FloatArray) -> None:
    """Fill ``out`` (R (d + 1), N) with ``M'`` from ``wbar'`` (R, N) and ``xt`` (d, N)."""
    r, n = wt.shape
    d = xt.shape[0]
    o3 = out.reshape(r, d + 1, n)
    np.multiply(wt[:, None, :], xt[None, :, :], out=o3[:, :d, :])
    o3[:, d, :] = wt


def _output_jacobian_t(params: CanfisParams, xt: FloatArray, wt: FloatArray) -> FloatArray:
    """:func:`output_jacobian` in column-major layout: shape (m, P, N), i.e. ``J'`` of (N, m P).

    ``result.reshape(m * P, N).T`` is the Fortran-ordered (N, m P) matrix with column
    ``j P + p`` = d O_j / d v_p.
    """
    d, n = xt.shape
    m, r = params.n_outputs, params.n_rules
    sel_t = _rule_mf_indicator(params.n_mfs).T  # (sum n_i, R)
    n_tot = sel_t.shape[0]
    theta = params.consequents  # (R, d+1, m)
    wc = (theta[:, :d, :].transpose(2, 0, 1).reshape(m * r, d) @ xt).reshape(m, r, n)
    wc += theta[:, d, :].T[:, :, None]
    wc *= wt  # wbar_r C_rj, (m, R, N)
    s_ik = sel_t @ wc  # (m, sum n_i, N)
    s_ik -= wc.sum(axis=1)[:, None, :] * (sel_t @ wt)
    idx = np.repeat(np.arange(d), params.n_mfs)
    inv_s = np.exp(-np.concatenate(params.log_widths))[:, None]
    z = (xt[idx] - np.concatenate(params.centers)[:, None]) * inv_s  # (sum n_i, N)
    jac = np.empty((m, 2, n_tot, n))
    np.multiply(s_ik, z * inv_s, out=jac[:, 0])
    np.multiply(s_ik, z * z, out=jac[:, 1])
    return jac.reshape(m, 2 * n_tot, n)


def premise_vector(prem: HasPremises) -> FloatArray:
    """Antecedent vector: all centres then all log-widths, shape (2 sum(n_i),)."""
    return np.concatenate([*prem.centers, *prem.log_widths])


def premises_from_vector(n_mfs: tuple[int, ...], v: FloatArray) -> Premises:
    """Inverse of :func:`premise_vector` for the given ``n_mfs``."""
    n_tot = sum(n_mfs)
    v = np.asarray(v, dtype=np.float64)
    if v.shape != (2 * n_tot,):
        raise ValueError(f"`v` has shape {v.shape}, expected ({2 * n_tot},)")
    cuts = np.cumsum(n_mfs)[:-1]
    return Premises(
        tuple(n_mfs), tuple(np.split(v[:n_tot], cuts)), tuple(np.split(v[n_tot:], cuts))
    )


