"""Variable projection for the one-step CANFIS fit: the problem, its QR and the ARX/GCV pieces.

The problem
-----------
With the premises ``V`` (centres and log-widths, see :mod:`ebs_surrogate.runtime.canfis`) fixed, the
outputs are linear in the consequents: ``O = M(V) theta`` (paper eq. 5-6). The training cost
(paper: ``T = 0.5 sum_j e_j' e_j``) is therefore *separable*::

    T(V, theta) = 0.5 || Y - M(V) theta ||_F^2   (+ 0.5 ridge || theta ||_F^2)

Variable projection (Golub & Pereyra 1973) eliminates ``theta``: ``theta*(V) = M(V)^+ Y`` (solved
by column-pivoted QR, never through ``(M'M)^-1``; ridge by appending ``sqrt(ridge) I`` rows) and
minimises the projected functional ``0.5 ||r(V)||^2`` with ``r(V) = (I - P_M(V)) Y``, where
``P_M = Q Q'`` is the orthogonal projector onto range(M). Kaufman's (1975) approximation of the
Jacobian of ``r`` is used, separately for each output column ``j``::

    J_j = -(I - P_M) (dM/dV) theta*_j

``(dM/dv) theta*`` is the analytic output Jacobian with the consequents frozen
(:func:`.jacobians.output_jacobian`). The LSE and the LM step are thus one problem:
every LM trial point is scored with its own optimal consequents, which avoids the stalls of the
classic alternation "LSE, then premise update with consequents frozen".

Levenberg-Marquardt (paper eq. 7)
---------------------------------
``V_new = V - (J'J + mu I)^-1 J'E``, computed stably and without forming any N x N ``Q``: the
blocked Householder QR of ``[M | Y]`` (LAPACK ``dgeqrt``, row blocks of ``CHUNK`` combined
TSQR-style), done anyway to score the point, keeps its compact reflectors; applying them to
``A_j = (dM/dV) theta_j`` (``dgemqrt``) gives ``(I - P_M) A`` up to an orthogonal factor, and
one more QR of those blocks gives ``R_J`` and ``Q_J' r``; each trial ``mu`` then solves
``min || [R_J; sqrt(mu) I] delta + [Q_J' r; 0] ||`` with ``lstsq`` (P x P sized). ``mu`` starts
at ``1e-3 max diag(J'J)``; after a successful step it is multiplied by
``max(1/3, 1 - (2 rho - 1)^3)`` (``rho`` = actual / predicted reduction), after a failed one by
``nu`` (2, doubling on consecutive failures) -- Nielsen's (1999) rule. The cost of each trial is
evaluated exactly with its own optimal consequents (QR of ``[M | Y]``). Working memory: one
N x (K + m) factor (the size of ``[M | Y]``) plus one row block of the Jacobian.

Inputs are min-max scaled to [0, 1] internally (so that ``mu I`` treats centres and log-widths
alike) and the parameters are mapped back exactly at the end. Widths are bounded below by
``min_width_fraction`` times the input range by clipping the log-width after each step.

Regularisation (shrinkage towards the ARX)
------------------------------------------
Least squares constrains only the blend of the rules, never each rule: a rule that sees almost
no data can take any consequents, and a free run that reaches it extrapolates with them.  The
cost therefore carries ``0.5 lam sum_r ||theta_r - theta_ARX||^2``: every rule is pulled towards
the linear ARX of the same regressors (``theta_ARX``, least squares on ``[x, 1]``; as the
normalised firings sum to one, a model whose rules all equal it *is* that ARX).  The data term of
rule ``r`` weighs its parameters by ``sum_n wbar_r(n)^2 [x_n, 1][x_n, 1]'``, so with one ``lam``
the pull is strong exactly where a rule has little firing mass: a rule nobody fires becomes the
ARX, a well-seen rule is left as the data say.

``lam`` (``ridge="gcv"``, the default) minimises generalised cross-validation,
``GCV(lam) = N ||r(lam)||^2 / (N - tr H(lam))^2`` (outputs scaled by their standard deviation
and pooled), computed from the SVD of the design matrix at the premises the (unregularised)
Levenberg-Marquardt fit reached, over a log grid from ``1e-14`` to ``1`` times the largest
squared singular value ``s_max^2`` (so the default is never zero: any direction of the
consequent space seen fourteen orders of magnitude less than the best-seen one is pulled to the ARX,
whatever the data say); the consequents are then solved again with it.

``lam`` has the unit of samples: a sample whose normalised firing is all on one rule, with every
scaled regressor at 1, adds 1 to that rule's diagonal, as ``lam`` does.  On a long record GCV
makes it vanishingly small (about 3e-10 on the brake actuator).  A floor for free-run models
was tried and is not used: 0.1 sample kept seed 2's free run on the actuator's panic stops
from running away (val2 fit -29 % -> 97 %), but the corner rules it pulls towards the ARX made
the surrogate of seed 0 fall to -97 bar at low pressure in closed loop.  On noise-free
interpolation data GCV picks the floor of its grid and the result is the paper's; on noisy data
it picks what generalises.  ``ridge=0`` is the paper's plain least squares; a
number fixes ``lam`` for the whole fit.  The ridge rows ``[sqrt(lam) I | sqrt(lam) theta_ARX]``
enter the blocked QR of ``[M | Y]`` like data rows.

"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..runtime.canfis import CanfisParams, FloatArray
from . import blockqr
from .blockqr import apply_qt, qrt, r_factor, square_r
from .fitchecks import check_array
from .jacobians import (
    _design_t,
    _firing_t,
    _output_jacobian_t,
    premise_vector,
    premises_from_vector,
)
from .partition import initial_premises

__all__ = ["Problem", "Point", "Factor", "solve_point", "lm_factor", "params_of", "to_original",
           "fit_arx", "gcv_ridge"]


@dataclass
class Factor:
    """QR of ``[M | Y]`` (plus ridge rows) in row blocks: ``R`` and the reflectors to apply Q'.

    Blocks ``B_i = Q_i [R_i; 0]`` (one per data chunk, then the ridge rows); if there is more
    than one block, ``[R_1; R_2; ...] = Q_0 R``. The reflectors are kept so that Kaufman's
    projection of the Jacobian costs one ``dgemqrt`` instead of a second factorisation.
    """

    blocks: list[tuple[FloatArray, FloatArray]]
    top: tuple[FloatArray, FloatArray] | None
    r: FloatArray


@dataclass(frozen=True)
class Point:
    """Premises ``v``, their optimal consequents ``theta`` (K, m) and the VarPro cost."""

    v: FloatArray
    theta: FloatArray
    cost: float


@dataclass(frozen=True)
class Problem:
    """Scaled training data (column-major: samples on the fast axis) and structure."""

    n_mfs: tuple[int, ...]
    Xt: FloatArray  # (d, N)
    Yt: FloatArray  # (m, N)
    ridge: float
    target: FloatArray | None = None  # (K, m) shrink target of the ridge rows (else zero)

    @property
    def n_cons(self) -> int:
        """Consequent parameters per output: ``R (d + 1)``."""
        return math.prod(self.n_mfs) * (len(self.n_mfs) + 1)

    def chunks(self) -> list[slice]:
        """Row blocks of nearly equal size, at most ``CHUNK`` rows each."""
        n = self.Xt.shape[1]
        edges = np.linspace(0, n, max(1, -(-n // blockqr.CHUNK)) + 1).astype(int)
        return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def solve_point(v: FloatArray, prob: Problem) -> tuple[Point, Factor]:
    """Optimal consequents for premises ``v``: blocked QR of ``[M | Y]``, then ``lstsq`` on R.

    With ``[M | Y] = Q [[R11, R12], [0, R22]]``: ``theta = lstsq(R11, R12)`` (the same minimum-norm
    solution as ``lstsq(M, Y)``) and ``2 T = ||R11 theta - R12||^2 + ||R22||^2``.
    """
    prem = premises_from_vector(prob.n_mfs, v)
    k, m = prob.n_cons, prob.Yt.shape[0]
    blocks = []
    for sl in prob.chunks():
        xt = prob.Xt[:, sl]
        rows = xt.shape[1]
        # C order: buf.T is the (rows, K + m) F matrix; a block with fewer rows than columns
        # is padded with zero rows (they change neither R nor the cost) so LAPACK's compact
        # reflectors have the full K + m columns.
        buf = np.zeros((k + m, max(rows, k + m)))
        _design_t(_firing_t(prem, xt), xt, buf[:k, :rows])
        buf[k:, :rows] = prob.Yt[:, sl]
        blocks.append(qrt(buf.T))
    if prob.ridge > 0:
        ridge_rows = np.zeros((k, k + m), order="F")
        ridge_rows[:, :k] = math.sqrt(prob.ridge) * np.eye(k)
        if prob.target is not None:
            ridge_rows[:, k:] = math.sqrt(prob.ridge) * prob.target
        blocks.append(qrt(ridge_rows))
    top = None
    r = square_r(blocks[0][0])
    if len(blocks) > 1:
        top = qrt(np.asfortranarray(np.vstack([square_r(b[0]) for b in blocks])))
        r = square_r(top[0])
    r11, r12, r22 = r[:k, :k], r[:k, k:], r[k:, k:]
    rcond = max(prob.Xt.shape[1], k) * np.finfo(np.float64).eps
    theta: FloatArray = np.linalg.lstsq(r11, r12, rcond=rcond)[0].astype(np.float64)
    res = r11 @ theta - r12
    cost = 0.5 * float(np.sum(res * res) + np.sum(r22 * r22))
    return Point(v, theta, cost), Factor(blocks, top, r)


def params_of(n_mfs: tuple[int, ...], v: FloatArray, theta: FloatArray) -> CanfisParams:
    """The CANFIS parameters of the premise vector ``v`` and the consequents ``theta``
    (shape ``(R (d + 1), m)``)."""
    prem = premises_from_vector(n_mfs, v)
    d = len(n_mfs)
    cons = theta.reshape(prem.n_rules, d + 1, -1)
    return CanfisParams(prem.n_mfs, prem.centers, prem.log_widths, cons)


def lm_factor(pt: Point, fac: Factor, prob: Problem) -> tuple[FloatArray, FloatArray]:
    """``R_J`` (P, P) and ``Q_J' r`` (P,) of Kaufman's projected Jacobian, never stored at size N.

    ``Q`` of ``[M | Y]`` (from :func:`solve_point`) applied to ``A_j = (dM/dV) theta_j``
    gives ``Q' A``; its rows from ``K`` on are ``(I - P_M) A`` in the orthonormal coordinates
    of the complement of range(M), where ``(I - P_M) Y`` is ``[R22; 0]``. So ``[-J_j, r_j]`` is
    represented by ``[(Q' A_j)[K:], [R22[:, j]; 0]]`` up to an orthogonal factor, and one more
    (blocked) QR of those blocks stacked over ``j`` yields the ``R`` factor of ``[J | r]``.
    """
    params = params_of(prob.n_mfs, pt.v, pt.theta)
    k, m = prob.n_cons, prob.Yt.shape[0]
    p = 2 * sum(prob.n_mfs)
    km = k + m
    heads: list[FloatArray] = []
    tails: list[list[FloatArray]] = [[] for _ in range(m)]
    for sl, vt in zip(prob.chunks(), fac.blocks, strict=False):
        xt = prob.Xt[:, sl]
        jac = _output_jacobian_t(params, xt, _firing_t(params, xt))
        rows = xt.shape[1]
        jt = jac.reshape(m * p, rows).T
        if rows < km:  # the zero rows solve_point padded the block with
            jt = np.vstack([jt, np.zeros((km - rows, m * p))])
        qa = apply_qt(vt, np.asfortranarray(jt))  # (rows, m P), F order
        head = np.zeros((km, m * p))
        h = min(km, qa.shape[0])
        head[:h] = qa[:h]
        heads.append(head)
        if qa.shape[0] > km:
            for j in range(m):
                tails[j].append(r_factor(qa[km:, j * p : (j + 1) * p]))
    if prob.ridge > 0:
        heads.append(np.zeros((km, m * p)))  # dM/dV vanishes on the ridge rows
    if fac.top is None:
        comp = heads[0][k:]
    else:
        comp = apply_qt(fac.top, np.asfortranarray(np.vstack(heads)))[k:]
    r22 = fac.r[k:, k:]
    parts = []
    for j in range(m):
        y_comp = np.zeros((comp.shape[0], 1))
        y_comp[:m, 0] = r22[:, j]
        parts.append(np.hstack([comp[:, j * p : (j + 1) * p], y_comp]))
        parts.extend(np.hstack([t, np.zeros((p, 1))]) for t in tails[j])
    raug = r_factor(np.vstack(parts))
    return -raug[:p, :p], raug[:p, p]


def to_original(
    n_mfs: tuple[int, ...], v: FloatArray, theta: FloatArray, lo: FloatArray, span: FloatArray
) -> CanfisParams:
    """Map parameters fitted on ``u' = (u - lo) / span`` back to original input units."""
    sc = params_of(n_mfs, v, theta)
    d = len(n_mfs)
    centers = tuple(lo[i] + span[i] * sc.centers[i] for i in range(d))
    widths = tuple(sc.log_widths[i] + math.log(span[i]) for i in range(d))
    cons = np.array(sc.consequents)
    cons[:, :d, :] /= span[None, :, None]
    cons[:, d, :] -= np.einsum("rij,i->rj", cons[:, :d, :], lo)
    return CanfisParams(n_mfs, centers, widths, cons)


def arx_scaled(Xs: FloatArray, Y: FloatArray) -> FloatArray:
    """Least-squares ``[x, 1] -> y`` on scaled regressors: shape (d + 1, m)."""
    a = np.hstack([Xs, np.ones((Xs.shape[0], 1))])
    return np.asarray(np.linalg.lstsq(a, Y, rcond=None)[0], dtype=np.float64)


def fit_arx(X: Any, Y: Any) -> CanfisParams:
    """The linear ARX ``y = A x + b`` of the same regressors, by least squares.

    Returned as a one-rule CANFIS model (one MF per input: the normalised firing is 1), so
    that every free-run, guard and FMU code path runs it unchanged.

    Parameters
    ----------
    X : array_like, shape (N, d)
    Y : array_like, shape (N, m)
    """
    Xa = check_array("X", X)
    Ya = check_array("Y", Y)
    lo = Xa.min(axis=0)
    span = Xa.max(axis=0) - lo
    span = np.where(span > 0, span, 1.0)
    coef = arx_scaled((Xa - lo) / span, Ya)
    d = Xa.shape[1]
    ones = (1,) * d
    v = premise_vector(initial_premises(ones, np.zeros(d), np.ones(d)))
    return to_original(ones, v, coef, lo, span)


_GCV_DECADES = 14  # GCV searches lam in [1e-14, 1] times the largest squared singular value


def _gcv_grid(
    s2: FloatArray, b2: FloatArray, r0: float, n: int, m: int
) -> tuple[float, FloatArray, FloatArray]:
    """GCV over the log grid: ``s2`` squared singular values, ``b2`` squared projections of the
    target on the left singular vectors (summed over outputs), ``r0`` the residual outside
    range(M), ``n`` samples, ``m`` outputs.  Returns the minimiser, the grid and the scores."""
    hi = float(s2.max()) if s2.size and s2.max() > 0 else 1.0
    grid = hi * np.logspace(-_GCV_DECADES, 0.0, 4 * _GCV_DECADES + 1)
    scores = np.empty(grid.size)
    for i, lam in enumerate(grid):
        f = lam / (s2 + lam)
        res = r0 + float(np.sum(f * f * b2))
        dof = n * m - m * float(np.sum(s2 / (s2 + lam)))
        scores[i] = n * m * res / dof**2 if dof > 0 else np.inf
    return float(grid[int(np.argmin(scores))]), grid, scores


def gcv_ridge(
    v: FloatArray, n_mfs: tuple[int, ...], Xt: FloatArray, Z: FloatArray
) -> float:
    """GCV choice of the shrinkage weight for premises ``v`` (module docstring).

    Parameters
    ----------
    v : ndarray
        Premise vector on scaled regressors.
    n_mfs : tuple of int
    Xt : ndarray, shape (d, N)
        Scaled regressors, samples on the fast axis.
    Z : ndarray, shape (N, m)
        Residuals of the ARX, each output divided by its standard deviation.
    """
    prob = Problem(n_mfs, Xt, np.ascontiguousarray(Z.T), 0.0)
    _, fac = solve_point(v, prob)
    k = prob.n_cons
    r = fac.r
    ur, s_vals, _ = np.linalg.svd(r[:k, :k])
    b = ur.T @ r[:k, k:]
    r22 = r[k:, k:]
    lam, _, _ = _gcv_grid(s_vals**2, np.sum(b * b, axis=1), float(np.sum(r22 * r22)),
                          Xt.shape[1], Z.shape[1])
    return lam
