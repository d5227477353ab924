"""Hybrid least-squares + Levenberg-Marquardt CANFIS training by variable projection.

The problem
-----------
With the premises ``V`` (centres and log-widths, see :mod:`ebs_surrogate.canfis`) fixed, the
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
blocked Householder QR of ``[M | Y]`` (LAPACK ``dgeqrt``, row blocks of ``_CHUNK`` combined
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

Focus
-----
``focus="prediction"`` (the paper's; the only one for static maps) minimises the one-step error.
``focus="simulation"`` (default when a :class:`~ebs_surrogate.simfocus.SimulationProblem` is
given: a NARX structure with fed-back outputs) starts from the prediction solution and minimises
the free-run error by output-error LM (:mod:`ebs_surrogate.simfocus`).

Stopping (``FitResult.status``)
-------------------------------
0 ``max_iter`` reached; 1 gradient test ``max_k |J_k' r| / (||J_k|| ||r||) < gtol`` (MINPACK's
scale-free cosine test); 2 relative cost reduction of an accepted step below ``tol``;
3 ``mu`` blew up (no step reduces the cost: a minimum to working precision);
4 the residual is exactly zero. With validation data, the parameters of the iteration with the
lowest validation RMSE are returned (like MATLAB ``anfis`` checking data).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg as sla
from threadpoolctl import threadpool_limits

from ..errors import ConvergenceWarning, DataError
from ..runtime.canfis import (
    CanfisParams,
    FloatArray,
    forward,
)
from .jacobians import (
    _design_t,
    _firing_t,
    _output_jacobian_t,
    premise_vector,
    premises_from_vector,
)
from .partition import initial_premises, project_premises
from .simfocus import SimulationProblem, fit_simulation

__all__ = ["FitResult", "fit_canfis", "fit_arx", "initial_premises", "gcv_ridge"]

_MU_MAX_REL = 1e12

Callback = Callable[[int, float, float | None], Any]


@dataclass(frozen=True)
class FitResult:
    """Outcome of :func:`fit_canfis`.

    Attributes
    ----------
    params : CanfisParams
        Fitted parameters (those of ``best_iter``), in original input units.
    success : bool
        True if a tolerance was met (status 1-4).
    status : int
        0 max_iter, 1 gtol, 2 tol, 3 mu blow-up, 4 zero residual.
    message : str
    n_iter : int
        Number of LM iterations performed.
    cost_history : list of float
        ``T = 0.5 ||r||^2`` at the start and after every iteration.
    val_history : list of float
        Validation RMSE (all outputs pooled) at the same points; empty without validation data.
    best_iter : int
        Iteration whose parameters are returned (of the last stage run).
    focus : str
        ``"prediction"`` or ``"simulation"``.
    ridge : float
        The regularisation weight used (chosen by GCV unless fixed).
    arx : CanfisParams or None
        The linear ARX of the same regressors (one rule), in original units.
    sim_cost_history : list of float
        Free-run (simulation-focus) cost per iteration; empty for the prediction focus.
    sim_message : str
        Why the simulation-focus stage stopped.
    kept_start : bool
        Iterations ran, yet every stage kept its start (iteration 0): the returned model is
        the untrained grid partition with (regularised) least-squares consequents.
    """

    params: CanfisParams
    success: bool
    status: int
    message: str
    n_iter: int
    cost_history: list[float] = field(default_factory=list)
    val_history: list[float] = field(default_factory=list)
    best_iter: int = 0
    focus: str = "prediction"
    ridge: float = 0.0
    arx: CanfisParams | None = None
    sim_cost_history: list[float] = field(default_factory=list)
    sim_message: str = ""
    kept_start: bool = False


# ----------------------------------------------------------------------------- validation


def _check_array(name: str, a: Any) -> FloatArray:
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"`{name}` must be a numeric array: {exc}") from exc
    if arr.ndim != 2:
        raise DataError(f"`{name}` has shape {arr.shape}, expected a 2-D array (N, columns)")
    bad = ~np.isfinite(arr)
    if bad.any():
        row, col = (int(v) for v in np.argwhere(bad)[0])
        what = "NaN" if np.isnan(arr[row, col]) else "inf"
        raise DataError(
            f"`{name}` contains {what} at row {row}, column {col} "
            f"({int(bad.sum())} non-finite values in total)"
        )
    return arr


def _check_n_mfs(n_mfs: int | Sequence[int], d: int) -> tuple[int, ...]:
    seq = [n_mfs] * d if isinstance(n_mfs, int | np.integer) else list(n_mfs)
    if len(seq) != d:
        raise DataError(f"`n_mfs` has length {len(seq)}, expected {d} (one per input column)")
    for i, n in enumerate(seq):
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise DataError(f"`n_mfs[{i}]` must be an integer >= 1, got {n!r}")
    return tuple(int(n) for n in seq)


def _validate(
    X: Any, Y: Any, n_mfs: int | Sequence[int], X_val: Any, Y_val: Any,
    max_iter: int, tol: float, gtol: float, ridge: float | str, min_width_fraction: float,
) -> tuple[FloatArray, FloatArray, tuple[int, ...], FloatArray | None, FloatArray | None]:
    if isinstance(max_iter, bool) or not isinstance(max_iter, int | np.integer) or max_iter < 0:
        raise DataError(f"`max_iter` must be an integer >= 0, got {max_iter!r}")
    for name, val in (("tol", tol), ("gtol", gtol)):
        if not (math.isfinite(val) and val >= 0):
            raise DataError(f"`{name}` must be a finite number >= 0, got {val!r}")
    if ridge != "gcv" and (
        isinstance(ridge, bool) or not isinstance(ridge, int | float)
        or not (math.isfinite(ridge) and ridge >= 0)
    ):
        raise DataError(f"`ridge` must be 'gcv' or a finite number >= 0, got {ridge!r}")
    if not (0 < min_width_fraction < 1):
        raise DataError(f"`min_width_fraction` must be in (0, 1), got {min_width_fraction!r}")
    Xa = _check_array("X", X)
    Ya = _check_array("Y", Y)
    n, d = Xa.shape
    if Ya.shape[0] != n:
        raise DataError(f"`Y` has shape {Ya.shape}, expected ({n}, {Ya.shape[1]})")
    m = Ya.shape[1]
    if d < 1 or m < 1:
        raise DataError(f"`X` and `Y` need at least one column; got {Xa.shape} and {Ya.shape}")
    nm = _check_n_mfs(n_mfs, d)
    span = Xa.max(axis=0) - Xa.min(axis=0) if n else np.zeros(d)
    for i in range(d):
        if not span[i] > 0:
            raise DataError(
                f"`X` column {i} is constant (value {float(Xa[0, i])!r}); "
                "drop it, it cannot be partitioned by membership functions"
            )
    check_size(nm, d, m, n)
    r = math.prod(nm)
    n_par = r * (d + 1) * m + 2 * sum(nm)
    if ridge == 0 and (n * m < n_par or n < r * (d + 1)):
        raise DataError(
            f"`X` has {n} samples but the model with n_mfs={nm} has {n_par} parameters "
            f"({r} rules x {d + 1} consequent terms x {m} outputs + {2 * sum(nm)} premise "
            f"parameters); with `ridge=0` give at least "
            f"{max(r * (d + 1), math.ceil(n_par / m))} samples, use fewer membership "
            "functions, or regularise (`ridge='gcv'`)"
        )
    if (X_val is None) != (Y_val is None):
        raise DataError("`X_val` and `Y_val` must be given together")
    Xv = Yv = None
    if X_val is not None:
        Xv = _check_array("X_val", X_val)
        Yv = _check_array("Y_val", Y_val)
        if Xv.shape[1] != d:
            raise DataError(f"`X_val` has shape {Xv.shape}, expected ({Xv.shape[0]}, {d})")
        if Yv.shape != (Xv.shape[0], m):
            raise DataError(f"`Y_val` has shape {Yv.shape}, expected ({Xv.shape[0]}, {m})")
        if Xv.shape[0] == 0:
            raise DataError("`X_val` has no rows")
    return Xa, Ya, nm, Xv, Yv


#: Largest number of rules a model may have (a grid of 4096 rules is already far beyond what
#: any data set here can support; larger grids are refused before anything is allocated).
MAX_RULES = 4096
#: Working memory the training may plan for, in bytes.
MEMORY_BUDGET = 4 * 1024**3


def check_size(n_mfs: Sequence[int], d: int, m: int, n: int) -> None:
    """Refuse, before allocating anything, a model too large to train.

    Raises
    ------
    DataError
        Naming ``n_mfs``, the number of rules and the memory the training would need.
    """
    rules = math.prod(int(v) for v in n_mfs)
    if rules > MAX_RULES:
        raise DataError(
            f"`n_mfs`={tuple(n_mfs)} gives {rules} rules (at most {MAX_RULES}); use fewer "
            "membership functions per term, 1 on most terms"
        )
    k = rules * (d + 1)
    p = k * m + 2 * sum(n_mfs)
    # One QR block of [M | Y], the Jacobian block, the LM normal matrix, the sensitivities.
    need = 8 * ((k + m) * min(n, _CHUNK) * 3 + p * p * 4 + 2 * m * p * min(n, _CHUNK))
    if need > MEMORY_BUDGET:
        raise DataError(
            f"`n_mfs`={tuple(n_mfs)} gives {rules} rules and {p} parameters; training would "
            f"need about {need / 1024**3:.1f} GiB (at most {MEMORY_BUDGET / 1024**3:.0f} GiB); "
            "use fewer membership functions"
        )


# ----------------------------------------------------------------------------- pieces


_CHUNK = 1 << 16  # rows per block of the blocked (TSQR) factorisations
_NB = 32  # block size of LAPACK's dgeqrt (level-3 BLAS even for narrow panels)


def _qrt(a: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Householder QR of a Fortran-ordered ``a`` in place (``dgeqrt``): reflectors ``V``, ``T``.

    ``dgeqrf`` falls back to unblocked level-2 code below 128 columns; ``dgeqrt`` stays blocked
    (recursive ``dgeqrt3``), about twice as fast here and insensitive to the BLAS thread count.
    """
    nb = max(1, min(_NB, *a.shape))
    v, t, info = sla.lapack.dgeqrt(nb, a, overwrite_a=True)
    if info != 0:  # pragma: no cover - LAPACK argument error
        raise RuntimeError(f"dgeqrt failed with info={info}")
    return v, t


def _apply_qt(vt: tuple[FloatArray, FloatArray], c: FloatArray) -> FloatArray:
    """``Q' c`` for the ``Q`` of :func:`_qrt` (``dgemqrt``), ``c`` Fortran-ordered, in place."""
    out, info = sla.lapack.dgemqrt(vt[0], vt[1], c, side="L", trans="T", overwrite_c=True)
    if info != 0:  # pragma: no cover - LAPACK argument error
        raise RuntimeError(f"dgemqrt failed with info={info}")
    return out


def _square_r(v: FloatArray) -> FloatArray:
    """Upper triangle of the ``dgeqrt`` output, zero-padded to (cols, cols)."""
    cols = v.shape[1]
    r = np.zeros((cols, cols))
    h = min(v.shape)
    r[:h] = np.triu(v[:h])
    return r


def _r_factor(a: FloatArray) -> FloatArray:
    """(cols, cols) ``R`` factor of any (rows, cols) matrix (copied to Fortran order)."""
    return _square_r(_qrt(np.array(a, order="F"))[0])


@dataclass
class _Factor:
    """QR of ``[M | Y]`` (plus ridge rows) in row blocks: ``R`` and the reflectors to apply Q'.

    Blocks ``B_i = Q_i [R_i; 0]`` (one per data chunk, then the ridge rows); if there is more
    than one block, ``[R_1; R_2; ...] = Q_0 R``. The reflectors are kept so that Kaufman's
    projection of the Jacobian costs one ``dgemqrt`` instead of a second factorisation.
    """

    blocks: list[tuple[FloatArray, FloatArray]]
    top: tuple[FloatArray, FloatArray] | None
    r: FloatArray


@dataclass(frozen=True)
class _Point:
    """Premises ``v``, their optimal consequents ``theta`` (K, m) and the VarPro cost."""

    v: FloatArray
    theta: FloatArray
    cost: float


@dataclass(frozen=True)
class _Problem:
    """Scaled training data (column-major: samples on the fast axis) and structure."""

    n_mfs: tuple[int, ...]
    Xt: FloatArray  # (d, N)
    Yt: FloatArray  # (m, N)
    ridge: float
    target: FloatArray | None = None  # (K, m) shrink target of the ridge rows (else zero)

    @property
    def n_cons(self) -> int:
        return math.prod(self.n_mfs) * (len(self.n_mfs) + 1)

    def chunks(self) -> list[slice]:
        """Row blocks of nearly equal size, at most ``_CHUNK`` rows each."""
        n = self.Xt.shape[1]
        edges = np.linspace(0, n, max(1, -(-n // _CHUNK)) + 1).astype(int)
        return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def _solve_point(v: FloatArray, prob: _Problem) -> tuple[_Point, _Factor]:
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
        blocks.append(_qrt(buf.T))
    if prob.ridge > 0:
        ridge_rows = np.zeros((k, k + m), order="F")
        ridge_rows[:, :k] = math.sqrt(prob.ridge) * np.eye(k)
        if prob.target is not None:
            ridge_rows[:, k:] = math.sqrt(prob.ridge) * prob.target
        blocks.append(_qrt(ridge_rows))
    top = None
    r = _square_r(blocks[0][0])
    if len(blocks) > 1:
        top = _qrt(np.asfortranarray(np.vstack([_square_r(b[0]) for b in blocks])))
        r = _square_r(top[0])
    r11, r12, r22 = r[:k, :k], r[:k, k:], r[k:, k:]
    rcond = max(prob.Xt.shape[1], k) * np.finfo(np.float64).eps
    theta: FloatArray = np.linalg.lstsq(r11, r12, rcond=rcond)[0].astype(np.float64)
    res = r11 @ theta - r12
    cost = 0.5 * float(np.sum(res * res) + np.sum(r22 * r22))
    return _Point(v, theta, cost), _Factor(blocks, top, r)


def _params(n_mfs: tuple[int, ...], v: FloatArray, theta: FloatArray) -> CanfisParams:
    prem = premises_from_vector(n_mfs, v)
    d = len(n_mfs)
    cons = theta.reshape(prem.n_rules, d + 1, -1)
    return CanfisParams(prem.n_mfs, prem.centers, prem.log_widths, cons)


def _lm_factor(pt: _Point, fac: _Factor, prob: _Problem) -> tuple[FloatArray, FloatArray]:
    """``R_J`` (P, P) and ``Q_J' r`` (P,) of Kaufman's projected Jacobian, never stored at size N.

    ``Q`` of ``[M | Y]`` (from :func:`_solve_point`) applied to ``A_j = (dM/dV) theta_j``
    gives ``Q' A``; its rows from ``K`` on are ``(I - P_M) A`` in the orthonormal coordinates
    of the complement of range(M), where ``(I - P_M) Y`` is ``[R22; 0]``. So ``[-J_j, r_j]`` is
    represented by ``[(Q' A_j)[K:], [R22[:, j]; 0]]`` up to an orthogonal factor, and one more
    (blocked) QR of those blocks stacked over ``j`` yields the ``R`` factor of ``[J | r]``.
    """
    params = _params(prob.n_mfs, pt.v, pt.theta)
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
        if rows < km:  # the zero rows _solve_point padded the block with
            jt = np.vstack([jt, np.zeros((km - rows, m * p))])
        qa = _apply_qt(vt, np.asfortranarray(jt))  # (rows, m P), F order
        head = np.zeros((km, m * p))
        h = min(km, qa.shape[0])
        head[:h] = qa[:h]
        heads.append(head)
        if qa.shape[0] > km:
            for j in range(m):
                tails[j].append(_r_factor(qa[km:, j * p : (j + 1) * p]))
    if prob.ridge > 0:
        heads.append(np.zeros((km, m * p)))  # dM/dV vanishes on the ridge rows
    if fac.top is None:
        comp = heads[0][k:]
    else:
        comp = _apply_qt(fac.top, np.asfortranarray(np.vstack(heads)))[k:]
    r22 = fac.r[k:, k:]
    parts = []
    for j in range(m):
        y_comp = np.zeros((comp.shape[0], 1))
        y_comp[:m, 0] = r22[:, j]
        parts.append(np.hstack([comp[:, j * p : (j + 1) * p], y_comp]))
        parts.extend(np.hstack([t, np.zeros((p, 1))]) for t in tails[j])
    raug = _r_factor(np.vstack(parts))
    return -raug[:p, :p], raug[:p, p]


def _to_original(
    n_mfs: tuple[int, ...], v: FloatArray, theta: FloatArray, lo: FloatArray, span: FloatArray
) -> CanfisParams:
    """Map parameters fitted on ``u' = (u - lo) / span`` back to original input units."""
    sc = _params(n_mfs, v, theta)
    d = len(n_mfs)
    centers = tuple(lo[i] + span[i] * sc.centers[i] for i in range(d))
    widths = tuple(sc.log_widths[i] + math.log(span[i]) for i in range(d))
    cons = np.array(sc.consequents)
    cons[:, :d, :] /= span[None, :, None]
    cons[:, d, :] -= np.einsum("rij,i->rj", cons[:, :d, :], lo)
    return CanfisParams(n_mfs, centers, widths, cons)


def _arx_scaled(Xs: FloatArray, Y: FloatArray) -> FloatArray:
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
    Xa = _check_array("X", X)
    Ya = _check_array("Y", Y)
    lo = Xa.min(axis=0)
    span = Xa.max(axis=0) - lo
    span = np.where(span > 0, span, 1.0)
    coef = _arx_scaled((Xa - lo) / span, Ya)
    d = Xa.shape[1]
    ones = (1,) * d
    v = premise_vector(initial_premises(ones, np.zeros(d), np.ones(d)))
    return _to_original(ones, v, coef, lo, span)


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
    prob = _Problem(n_mfs, Xt, np.ascontiguousarray(Z.T), 0.0)
    _, fac = _solve_point(v, prob)
    k = prob.n_cons
    r = fac.r
    ur, s_vals, _ = np.linalg.svd(r[:k, :k])
    b = ur.T @ r[:k, k:]
    r22 = r[k:, k:]
    lam, _, _ = _gcv_grid(s_vals**2, np.sum(b * b, axis=1), float(np.sum(r22 * r22)),
                          Xt.shape[1], Z.shape[1])
    return lam


# ----------------------------------------------------------------------------- driver


def fit_canfis(
    X: Any,
    Y: Any,
    n_mfs: int | Sequence[int],
    *,
    max_iter: int = 100,
    tol: float = 1e-7,
    gtol: float = 1e-9,
    ridge: float | str = "gcv",
    X_val: Any = None,
    Y_val: Any = None,
    min_width_fraction: float = 1e-3,
    callback: Callback | None = None,
    select: Callable[[CanfisParams], float] | None = None,
    focus: str | None = None,
    simulation: SimulationProblem | None = None,
    sim_max_iter: int = 20,
    sim_validation: Sequence[tuple[FloatArray, FloatArray]] = (),
    sim_callback: Callback | None = None,
) -> FitResult:
    """Fit a CANFIS model by variable-projection Levenberg-Marquardt (see module docstring).

    Parameters
    ----------
    X : array_like, shape (N, d)
        Inputs; every column must vary.
    Y : array_like, shape (N, m)
        Targets.
    n_mfs : int or sequence of int (length d)
        Gaussian MFs per input (>= 1).
    max_iter : int
        Maximum number of LM iterations.
    tol : float
        Stop when an accepted step reduces the cost by less than ``tol`` (relative).
    gtol : float
        Stop when the cosine gradient test falls below ``gtol``.
    ridge : float or "gcv"
        Weight ``lam`` of the shrinkage ``0.5 lam sum_r ||theta_r - theta_ARX||^2`` of every
        rule's consequents towards the linear ARX (in the internally [0, 1]-scaled inputs);
        ``"gcv"`` (default) chooses it by generalised cross-validation, ``0`` is plain least
        squares (module docstring).
    X_val, Y_val : array_like, shapes (N_val, d), (N_val, m), optional
        Checking data; the iteration with the lowest validation RMSE is returned.
    min_width_fraction : float
        Lower bound on each MF width, as a fraction of its input's training range.
    callback : callable, optional
        ``callback(iteration, cost, val_rmse_or_None)`` after the start and each iteration.
    select : callable, optional
        ``select(params) -> score`` of an iterate (lower is better; NaN counts as worst), used
        instead of the validation RMSE to pick the returned iterate -- e.g. the free-run
        (simulation) error of a NARX model, which the one-step cost does not see.  Not
        together with ``X_val``.
    focus : {"prediction", "simulation"}, optional
        What the fit minimises: the one-step error, or the free-run error (needs
        ``simulation``).  Default: ``"simulation"`` when ``simulation`` is given, else
        ``"prediction"``.
    simulation : SimulationProblem, optional
        The NARX recursion and the training records (rows of ``X``/``Y`` must be their
        series-parallel matrices); its ``x_lo``/``x_span`` are set here.
    sim_max_iter : int
        Output-error LM iterations at most.
    sim_validation : sequence of (U, Y)
        Records whose windowed free-run cost picks the returned simulation iterate.
    sim_callback : callable, optional
        ``callback(iteration, cost, val_cost_or_None)`` of the simulation stage.

    Returns
    -------
    FitResult

    Raises
    ------
    DataError
        Invalid arrays or options (message names the argument).
    """
    # One BLAS thread: the blocked QRs here are small enough that OpenBLAS threading costs
    # more than it gains (about 2x slower with 2 threads on a 2-core machine), and the thread
    # count must not change the result (determinism across machines with the same BLAS).
    with threadpool_limits(limits=1, user_api="blas"):
        return _fit_canfis(
            X, Y, n_mfs, max_iter=max_iter, tol=tol, gtol=gtol, ridge=ridge, X_val=X_val,
            Y_val=Y_val, min_width_fraction=min_width_fraction, callback=callback,
            select=select, focus=focus, simulation=simulation, sim_max_iter=sim_max_iter,
            sim_validation=sim_validation, sim_callback=sim_callback,
        )


def _fit_canfis(
    X: Any,
    Y: Any,
    n_mfs: int | Sequence[int],
    *,
    max_iter: int,
    tol: float,
    gtol: float,
    ridge: float | str,
    X_val: Any,
    Y_val: Any,
    min_width_fraction: float,
    callback: Callback | None,
    select: Callable[[CanfisParams], float] | None,
    focus: str | None,
    simulation: SimulationProblem | None,
    sim_max_iter: int,
    sim_validation: Sequence[tuple[FloatArray, FloatArray]],
    sim_callback: Callback | None,
) -> FitResult:
    """:func:`fit_canfis` without the BLAS thread limit."""
    if select is not None and X_val is not None:
        raise DataError("`select` and `X_val` are exclusive: give one way to pick the iterate")
    if focus is None:
        focus = "simulation" if simulation is not None else "prediction"
    if focus not in ("prediction", "simulation"):
        raise DataError(f"`focus` must be 'prediction' or 'simulation', got {focus!r}")
    if focus == "simulation" and simulation is None:
        raise DataError("`focus='simulation'` needs `simulation` (the NARX recursion)")
    if isinstance(sim_max_iter, bool) or not isinstance(sim_max_iter, int) or sim_max_iter < 0:
        raise DataError(f"`sim_max_iter` must be an integer >= 0, got {sim_max_iter!r}")
    Xa, Ya, nm, Xv, Yv = _validate(
        X, Y, n_mfs, X_val, Y_val, max_iter, tol, gtol, ridge, min_width_fraction
    )
    n, d = Xa.shape
    lo = Xa.min(axis=0)
    span = Xa.max(axis=0) - lo
    Xs = (Xa - lo) / span
    Xvs = None if Xv is None else (Xv - lo) / span
    n_tot = sum(nm)
    lw_min = math.log(min_width_fraction)

    selecting = Xvs is not None or select is not None

    def val_rmse(pt: _Point) -> float | None:
        if select is not None:
            score = float(select(_to_original(nm, pt.v, pt.theta, lo, span)))
            return score if math.isfinite(score) else math.inf
        if Xvs is None or Yv is None:
            return None
        e = forward(_params(nm, pt.v, pt.theta), Xvs) - Yv
        return math.sqrt(float(np.mean(e * e)))

    v0 = premise_vector(initial_premises(nm, np.zeros(d), np.ones(d)))
    v0[n_tot:] = np.maximum(v0[n_tot:], lw_min)
    arx = _arx_scaled(Xs, Ya)  # (d + 1, m)
    target = np.tile(arx, (math.prod(nm), 1))  # every rule's consequents = the ARX
    Xt = np.ascontiguousarray(Xs.T)
    Z = None
    if ridge == "gcv":
        sig = Ya.std(axis=0)
        Z = (Ya - Xs @ arx[:d] - arx[d]) / np.where(sig > 0, sig, 1.0)
        lam = 0.0  # the premises are fitted unregularised; GCV picks lam at the result
    else:
        lam = float(ridge)
    prob = _Problem(nm, Xt, np.ascontiguousarray(Ya.T), lam, target if lam > 0 else None)
    del Xs
    pt, fac = _solve_point(v0, prob)
    cost_hist = [pt.cost]
    val0 = val_rmse(pt)
    val_hist = [] if val0 is None else [val0]
    best_pt, best_val, best_iter = pt, val0, 0
    if callback is not None:
        callback(0, pt.cost, val0)

    p = 2 * n_tot
    status, message, it, mu, nu = 0, "", 0, -1.0, 2.0
    while it < max_iter:
        if pt.cost == 0.0:
            status, message = 4, "the residual is exactly zero"
            break
        r_j, qtr = _lm_factor(pt, fac, prob)
        del fac  # N-sized; the accepted trial brings its own
        grad = r_j.T @ qtr  # J' r
        col_norm = np.sqrt(np.einsum("ij,ij->j", r_j, r_j))
        free = grad.copy()
        free[n_tot:][(pt.v[n_tot:] <= lw_min) & (grad[n_tot:] > 0)] = 0.0
        r_norm = math.sqrt(2.0 * pt.cost)
        cosines = np.abs(free) / np.where(col_norm > 0, col_norm * r_norm, np.inf)
        if float(cosines.max()) < gtol:
            status, message = 1, f"gradient test below gtol={gtol:g}"
            break
        scale = float(np.max(col_norm**2)) if np.any(col_norm > 0) else 1.0
        if mu < 0:
            mu = 1e-3 * scale
        rhs = np.concatenate([-qtr, np.zeros(p)])
        new_pt: _Point | None = None
        rel = 0.0
        while mu <= _MU_MAX_REL * scale:
            step = np.linalg.lstsq(np.vstack([r_j, math.sqrt(mu) * np.eye(p)]), rhs,
                                   rcond=None)[0]
            v_try = project_premises(pt.v + step, nm, lw_min)
            step = v_try - pt.v
            predicted = 0.5 * float(step @ (mu * step - grad))
            if not np.any(step) or predicted <= 0:
                mu, nu = mu * nu, 2.0 * nu
                continue
            trial, trial_fac = _solve_point(v_try, prob)
            if trial.cost < pt.cost:
                rho = (pt.cost - trial.cost) / predicted
                mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                mu, nu = max(mu, 1e-20 * scale), 2.0
                rel = (pt.cost - trial.cost) / pt.cost
                new_pt, fac = trial, trial_fac
                del trial_fac  # one N-sized factor alive at a time
                break
            del trial_fac
            mu, nu = mu * nu, 2.0 * nu
        it += 1
        if new_pt is None:
            status = 3
            message = "mu blew up: no step reduces the cost (a minimum to working precision)"
            cost_hist.append(pt.cost)
            if val_hist:
                val_hist.append(val_hist[-1])
            if callback is not None:
                callback(it, pt.cost, val_hist[-1] if val_hist else None)
            break
        pt = new_pt
        cost_hist.append(pt.cost)
        vv = val_rmse(pt)
        if vv is not None:
            val_hist.append(vv)
            if best_val is None or vv < best_val:
                best_pt, best_val, best_iter = pt, vv, it
        if callback is not None:
            callback(it, pt.cost, vv)
        if rel < tol:
            status, message = 2, f"relative cost reduction below tol={tol:g}"
            break
    if status == 0:
        message = f"reached max_iter={max_iter} without meeting tol or gtol"
        if not selecting and focus == "prediction":
            warnings.warn(
                f"CANFIS training stopped at max_iter={max_iter} without meeting tol={tol:g} "
                f"or gtol={gtol:g}; increase `max_iter`, loosen `tol`, use fewer membership "
                "functions, or pass validation data (`X_val`, `Y_val`) to pick the best "
                "iteration",
                ConvergenceWarning,
                stacklevel=2,
            )
    if not selecting:
        best_pt, best_iter = pt, it
    if Z is not None:
        # GCV at the fitted premises, then the consequents again with that shrinkage.
        lam = gcv_ridge(best_pt.v, nm, Xt, Z)
        del Z
        prob = dataclasses.replace(prob, ridge=lam, target=target)
        best_pt = _solve_point(best_pt.v, prob)[0]
    arx_params = _to_original((1,) * d, premise_vector(initial_premises(
        (1,) * d, np.zeros(d), np.ones(d))), arx, lo, span)
    if focus == "prediction" or simulation is None:
        return FitResult(
            params=_to_original(nm, best_pt.v, best_pt.theta, lo, span), success=status > 0,
            status=status, message=message, n_iter=it, cost_history=cost_hist,
            val_history=val_hist, best_iter=best_iter, focus=focus, ridge=lam, arx=arx_params,
            kept_start=it > 0 and best_iter == 0,
        )
    sim = dataclasses.replace(simulation, x_lo=lo, x_span=span, arx=arx)
    res = fit_simulation(
        sim, nm, best_pt.v, best_pt.theta, shrink_target=target, lam=lam, lw_min=lw_min,
        max_iter=sim_max_iter, validation=sim_validation, callback=sim_callback,
    )
    return FitResult(
        params=_to_original(nm, res.v, res.theta, lo, span), success=True, status=status,
        message=message, n_iter=it, cost_history=cost_hist, val_history=res.val_history,
        best_iter=res.best_iter, sim_cost_history=res.cost_history, sim_message=res.message,
        focus=focus, ridge=lam, arx=arx_params,
        kept_start=it + res.n_iter > 0 and best_iter == 0 and res.best_iter == 0,
    )
