"""Simulation-focus (output-error) Levenberg-Marquardt training of a NARX CANFIS model.

Why
---
A NARX model is used in free run: its fed-back regressors are its own past predictions.  The
prediction-focus fit (:func:`ebs_surrogate.training.fit_canfis`) minimises the one-step error,
where the fed-back regressors are measured values; nothing there sees how errors propagate
through the recursion.  This module minimises the free-run error itself, as MATLAB's ``nlarx``
does with ``Focus = 'simulation'``.

The cost
--------
The records are cut into windows of at most ``window`` predicted samples.  Each window starts
from the *measured* history (inputs and outputs over ``max_lag`` samples before it) and is then
simulated in free run, guarded exactly as :class:`ebs_surrogate.narx.FreeRun` guards it.  With
``e_j`` the free-run error of output ``j`` over all windows and ``sigma_j`` its standard
deviation in the training data::

    T(phi) = 0.5 sum_j ||e_j||^2 / sigma_j^2 + 0.5 lam sum_j ||theta_j - theta0_j||^2 / sigma_j^2

``phi`` holds every parameter: premises (centres and log-widths on [0, 1]-scaled regressors, as
in the prediction fit) and consequents ``theta``.  ``theta0`` is the consequent shrink target (the
linear ARX of the same regressors, repeated for every rule) and ``lam`` the regularisation weight
chosen for the prediction fit (see :mod:`ebs_surrogate.training`): the same penalty, so a rule
with little data stays close to the ARX in both fits.

Windows (rather than one free run of each whole record) make the problem better conditioned --
an error can only accumulate over one window -- and let every window run at once: the recursion
is a Python loop over the ``window`` samples with numpy work over all windows, instead of a loop
over every sample.  This is output-error "multiple shooting" with the shooting states fixed to
the data (no continuity constraints): cheap, and with windows much longer than the plant's
settling time it measures the same free-run behaviour as one long run.

Sensitivities
-------------
Forward sensitivities through the recursion.  With ``x(k)`` the scaled regressors, ``f`` the
CANFIS map and ``S(k) = d yhat(k) / d phi``::

    S(k) = df/dphi (x(k)) + sum_t df/dx_t (x(k)) * dx_t(k)/dphi,
    dx_t(k)/dphi = (1 / span_t) sum_{parts (output j, lag l, gain g) of term t} g S_j(k - l)

with ``S = 0`` on measured history, and zero wherever the guard bounded the value (the bounded
value does not depend on ``phi``).  ``J'J`` and ``J'e`` are accumulated window block by window
block; the Levenberg-Marquardt step uses Nielsen's damping rule on ``J'J + mu I`` (Cholesky, with
``lstsq`` as a fall-back), every trial scored by a free run of all windows.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from ..runtime.canfis import (
    CanfisParams,
    FloatArray,
    _rule_mf_indicator,
)
from .jacobians import (
    _output_jacobian,
    premises_from_vector,
)
from .partition import project_premises

__all__ = ["Part", "SimulationProblem", "SimFitResult", "fit_simulation"]

#: ``(is_output, column, lag, gain)``: one part of a regressor term.
Part = tuple[bool, int, int, float]
BoolArray = NDArray[np.bool_]

_MU_MAX = 1e12


@dataclass(frozen=True)
class SimulationProblem:
    """What the output-error fit needs besides the parameters.

    Parameters
    ----------
    terms : sequence of sequence of Part
        For each regressor term (model-input order) its parts ``(is_output, column, lag,
        gain)``: the term's value is ``sum gain * signal(k - lag)``.
    records : sequence of (U, Y)
        Training records: inputs ``(n, n_u)`` and measured outputs ``(n, m)``.
    guard_x : (ndarray, ndarray)
        Lower and upper guard bounds of the regressors (original units).
    guard_y : (ndarray, ndarray)
        Lower and upper guard bounds of the outputs.
    window : int
        Predicted samples per window at most.
    x_lo, x_span : ndarray of shape (d,)
        The scaling of the regressors, ``x_s = (x - x_lo) / x_span`` (set by
        :func:`ebs_surrogate.training.fit_canfis` from the training range).
    arx : ndarray of shape (d + 1, m), optional
        The ARX of the same regressors on scaled regressors (set by ``fit_canfis``): it
        predicts the fed-back outputs while a state term is outside its bounds, as in
        :class:`ebs_surrogate.narx.FreeRun`.
    """

    terms: tuple[tuple[Part, ...], ...]
    records: tuple[tuple[FloatArray, FloatArray], ...]
    guard_x: tuple[FloatArray, FloatArray]
    guard_y: tuple[FloatArray, FloatArray]
    window: int = 1000
    x_lo: FloatArray = field(default_factory=lambda: np.zeros(0))
    x_span: FloatArray = field(default_factory=lambda: np.zeros(0))
    arx: FloatArray | None = None

    @property
    def state_terms(self) -> list[int]:
        """Terms made of fed-back outputs only (outside their bounds the ARX takes over)."""
        return [i for i, t in enumerate(self.terms) if all(is_y for is_y, _, _, _ in t)]

    @property
    def fed_back(self) -> list[int]:
        """Output columns that some term feeds back."""
        return sorted({j for t in self.terms for is_y, j, _, _ in t if is_y})

    @property
    def max_lag(self) -> int:
        return max(lag for t in self.terms for _, _, lag, _ in t)


@dataclass(frozen=True)
class SimFitResult:
    """Outcome of :func:`fit_simulation` (parameters in scaled coordinates)."""

    v: FloatArray
    theta: FloatArray  # (K, m), for the original (unscaled) outputs
    n_iter: int
    cost_history: list[float]
    best_iter: int
    message: str
    val_history: list[float]


class _Windows:
    """All windows of some records, stacked for vectorised free runs.

    Arrays have a leading window axis and a time axis of ``lag + L`` samples (history first).
    """

    def __init__(self, records: Sequence[tuple[FloatArray, FloatArray]], lag: int,
                 window: int) -> None:
        starts: list[tuple[int, int, int]] = []  # (record, first predicted sample, length)
        for i, (u, _) in enumerate(records):
            n = u.shape[0]
            k = lag
            while k < n:
                length = min(window, n - k)
                starts.append((i, k, length))
                k += length
        L = max(s[2] for s in starts)
        W = len(starts)
        n_u = records[0][0].shape[1]
        m = records[0][1].shape[1]
        self.U = np.zeros((W, lag + L, n_u))
        self.Y = np.zeros((W, lag + L, m))
        self.mask = np.zeros((W, L), dtype=bool)
        for w, (i, k, length) in enumerate(starts):
            u, y = records[i]
            seg = slice(k - lag, k + length)
            self.U[w, : lag + length] = u[seg]
            self.Y[w, : lag + length] = y[seg]
            if length < L:  # pad with the last sample (kept finite, masked out)
                self.U[w, lag + length :] = u[k + length - 1]
                self.Y[w, lag + length :] = y[k + length - 1]
            self.mask[w, :length] = True
        self.lag, self.L, self.W = lag, L, W
        self.n_samples = int(self.mask.sum())


class _Model:
    """CANFIS maths on scaled regressors, vectorised over windows (training only)."""

    def __init__(self, n_mfs: tuple[int, ...], m: int) -> None:
        self.n_mfs = n_mfs
        self.d = len(n_mfs)
        self.m = m
        self.R = math.prod(n_mfs)
        self.K = self.R * (self.d + 1)
        self.n_prem = 2 * sum(n_mfs)
        self.P = self.n_prem + self.K * m
        self.grid = np.indices(n_mfs).reshape(self.d, -1)  # (d, R)
        self.sel = _rule_mf_indicator(n_mfs)

    def params(self, phi: FloatArray) -> CanfisParams:
        prem = premises_from_vector(self.n_mfs, phi[: self.n_prem])
        theta = phi[self.n_prem :].reshape(self.m, self.K).T  # (K, m)
        cons = theta.reshape(self.R, self.d + 1, self.m)
        return CanfisParams(prem.n_mfs, prem.centers, prem.log_widths, cons)

    def stepper(self, p: CanfisParams) -> Callable[[FloatArray], FloatArray]:
        """A lean ``xs (W, d) -> outputs (W, m)`` for the free-run loop (constants folded)."""
        d, m, R = self.d, self.m, self.R
        cen = [c[None, :] for c in p.centers]
        inv = [np.exp(-lw)[None, :] for lw in p.log_widths]
        theta = p.consequents
        tx = theta[:, :d, :].transpose(1, 2, 0).reshape(d, m * R)  # (d, m R)
        tc = theta[:, d, :].T.reshape(1, m * R)

        def run(xs: FloatArray) -> FloatArray:
            W = xs.shape[0]
            z = (xs[:, 0:1] - cen[0]) * inv[0]
            logw = -0.5 * z * z
            for i in range(1, d):
                z = (xs[:, i : i + 1] - cen[i]) * inv[i]
                logw = (logw[:, :, None] - 0.5 * (z * z)[:, None, :]).reshape(W, -1)
            logw -= logw.max(axis=1, keepdims=True)
            w = np.exp(logw)
            w /= w.sum(axis=1, keepdims=True)
            c = (xs @ tx + tc).reshape(W, m, R)
            return np.einsum("wjr,wr->wj", c, w)

        return run

    def evaluate(
        self, p: CanfisParams, xs: FloatArray, grad: bool
    ) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
        """Outputs (W, m); with ``grad`` also d out / d phi (W, m, P) and d out / d xs (W, m, d)."""
        W = xs.shape[0]
        d, m, R = self.d, self.m, self.R
        z_parts = []
        logw = np.zeros((W, 1))
        for i in range(d):
            z = (xs[:, i : i + 1] - p.centers[i]) * np.exp(-p.log_widths[i])  # (W, n_i)
            z_parts.append(z)
            logw = (logw[:, :, None] - 0.5 * (z * z)[:, None, :]).reshape(W, -1)
        logw -= logw.max(axis=1, keepdims=True)
        w = np.exp(logw)
        w /= w.sum(axis=1, keepdims=True)  # (W, R)
        theta = p.consequents  # (R, d+1, m)
        c = np.einsum("wi,rij->wjr", xs, theta[:, :d, :]) + theta[:, d, :].T[None]  # (W, m, R)
        out = np.einsum("wr,wjr->wj", w, c)
        if not grad:
            return out, None, None
        dphi = np.zeros((W, m, self.P))
        dphi[:, :, : self.n_prem] = _output_jacobian(p, xs, w)
        mrow = np.empty((W, R, d + 1))
        np.multiply(w[:, :, None], xs[:, None, :], out=mrow[:, :, :d])
        mrow[:, :, d] = w
        mrow2 = mrow.reshape(W, self.K)
        for j in range(m):
            off = self.n_prem + j * self.K
            dphi[:, j, off : off + self.K] = mrow2
        # d out_j / d x_i = sum_r w_r p_rij + sum_r w_r g_ri (C_rj - out_j),
        # g_ri = d log mu_{i, k_i(r)} / d x_i = -z / s.
        dx = np.einsum("wr,rij->wji", w, theta[:, :d, :])
        dev = (c - out[:, :, None]) * w[:, None, :]  # (W, m, R)
        for i in range(d):
            g = -z_parts[i] * np.exp(-p.log_widths[i])  # (W, n_i)
            dx[:, :, i] += np.einsum("wjr,wr->wj", dev, g[:, self.grid[i]])
        return out, dphi, dx


class _Gather:
    """The regressors of predicted sample ``t`` of every window, ``x(t) = xu[:, t] + ...``.

    The input parts of every term are summed once for all samples (``xu``, shape (W, L, d));
    per sample only the fed-back parts are gathered, ``yhat[:, lag + t - l_p, j_p]``, and mixed
    into the terms by one small matrix ``G`` (parts x terms, the gains).
    """

    def __init__(self, prob: SimulationProblem, win: _Windows) -> None:
        lag, L = win.lag, win.L
        d = len(prob.terms)
        self.xu = np.zeros((win.W, L, d))
        lags: list[int] = []
        cols: list[int] = []
        gains: list[tuple[int, float]] = []
        for ti, parts in enumerate(prob.terms):
            for is_y, j, plag, gain in parts:
                if is_y:
                    lags.append(plag)
                    cols.append(j)
                    gains.append((ti, gain))
                else:
                    self.xu[:, :, ti] += gain * win.U[:, lag - plag : lag - plag + L, j]
        self.G = np.zeros((len(lags), d))
        for row, (ti, gain) in enumerate(gains):
            self.G[row, ti] = gain
        self.lags = np.array(lags, dtype=int)
        self.cols = np.array(cols, dtype=int)
        self.lag = lag

    def __call__(self, yhat: FloatArray, t: int) -> FloatArray:
        if not self.lags.size:
            return self.xu[:, t]
        fed = yhat[:, self.lag + t - self.lags, self.cols]  # (W, n_parts)
        return np.asarray(self.xu[:, t] + fed @ self.G)


@dataclass
class _Forward:
    """One guarded free run of every window (what the sensitivity pass reuses)."""

    p: CanfisParams
    cost: float
    hits: int
    e: FloatArray  # (W, L, m) weighted residuals, zero outside the mask
    xs_all: FloatArray  # (W, L, d) scaled (guarded) regressors
    xhit_all: BoolArray  # (W, L, d) where the guard bounded a regressor
    yhit_all: BoolArray  # (W, L, m) where the guard bounded an output


def _forward(
    prob: SimulationProblem, mdl: _Model, phi: FloatArray, win: _Windows, sigma: FloatArray,
) -> _Forward:
    """Free run of every window (phi in model units): cost ``0.5 sum (e / sigma)^2``."""
    p = mdl.params(phi)
    lag, L, W, m, d = win.lag, win.L, win.W, mdl.m, mdl.d
    yhat = win.Y.copy()  # history measured; predictions overwrite from `lag` on
    xlo, xhi = prob.guard_x
    ylo, yhi = prob.guard_y
    inv_span = 1.0 / prob.x_span
    xs_all = np.empty((W, L, d))
    xhit_all = np.empty((W, L, d), dtype=bool)
    yhit_all = np.empty((W, L, m), dtype=bool)
    step = mdl.stepper(p)
    gather = _Gather(prob, win)
    states = prob.state_terms if prob.arx is not None else []
    fed = prob.fed_back
    for t in range(L):
        x = gather(yhat, t)
        xg = np.clip(x, xlo, xhi)
        np.not_equal(xg, x, out=xhit_all[:, t])
        xs = xs_all[:, t]
        np.multiply(xg - prob.x_lo, inv_span, out=xs)
        out = step(xs)
        fallback = None
        if states:
            fallback = xhit_all[:, t, states].any(axis=1)  # (W,)
            if fallback.any():
                assert prob.arx is not None
                ya = xs @ prob.arx[:d] + prob.arx[d]
                sel = np.ix_(np.flatnonzero(fallback), np.asarray(fed, dtype=np.intp))
                out[sel] = ya[sel]
        bad = ~np.isfinite(out)
        if bad.any():
            out = np.where(bad, yhat[:, lag + t - 1], out)
        og = np.clip(out, ylo, yhi)
        yhit_all[:, t] = (og != out) | bad
        if fallback is not None:
            yhit_all[fallback, t] = True  # the ARX output does not depend on phi
        yhat[:, lag + t] = og
    mask = win.mask
    e = (win.Y[:, lag:] - yhat[:, lag:]) * (1.0 / sigma)  # (W, L, m)
    e[~mask] = 0.0
    cost = 0.5 * float(np.sum(e * e))
    hits = int(np.sum((xhit_all.any(axis=2) | yhit_all.any(axis=2)) & mask))
    return _Forward(p, cost, hits, e, xs_all, xhit_all, yhit_all)


def _sensitivities(
    prob: SimulationProblem, mdl: _Model, fw: _Forward, win: _Windows, sigma: FloatArray,
    col_scale: FloatArray | None = None, collect: list[FloatArray] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """``J'J`` and ``J'e`` of the free run ``fw`` (forward sensitivities, module docstring).

    The derivatives of the map at every visited point are computed in one vectorised pass;
    only the linear sensitivity recursion runs sample by sample.  ``col_scale`` maps the
    sensitivities to the optimiser's parameters; ``collect`` (tests) receives the weighted
    residuals and Jacobian rows, ``[e | J]``.
    """
    L, W, m, P, d = win.L, win.W, mdl.m, mdl.P, mdl.d
    inv_span = 1.0 / prob.x_span
    _, dphi_flat, dx_flat = mdl.evaluate(fw.p, fw.xs_all.reshape(W * L, d), True)
    assert dphi_flat is not None and dx_flat is not None
    S = dphi_flat.reshape(W, L, m, P)  # becomes the sensitivities, in place
    if col_scale is not None:
        S *= col_scale
    dx = dx_flat.reshape(W, L, m, d) * (~fw.xhit_all * inv_span)[:, :, None, :]
    # Feedback paths: d x_t / d yhat_j(k - l) = gain / span_t for every output part (j, l).
    paths: dict[tuple[int, int], FloatArray] = {}
    for ti, parts in enumerate(prob.terms):
        for is_y, j, tlag, gain in parts:
            if is_y:
                c = gain * dx[:, :, :, ti]  # (W, L, m)
                key = (j, tlag)
                paths[key] = c if key not in paths else paths[key] + c
    mask = win.mask
    keep = (~fw.yhit_all & mask[:, :, None])[..., None]  # (W, L, m, 1)
    plan = sorted(paths.items())
    for t in range(L):
        st = S[:, t]
        for (j, tlag), c in plan:
            if t - tlag >= 0:
                st += c[:, t, :, None] * S[:, t - tlag, j, None, :]
        st *= keep[:, t]
    S *= (1.0 / sigma)[None, None, :, None]
    J = S.reshape(W * L * m, P)
    ev = fw.e.reshape(W * L * m)
    jtj = J.T @ J
    jte = J.T @ ev
    if collect is not None:
        rows = np.repeat(mask.reshape(-1), m)
        collect.append(np.hstack([ev[rows, None], J[rows]]))
    return jtj, jte


def _run(
    prob: SimulationProblem, mdl: _Model, phi: FloatArray, win: _Windows, sigma: FloatArray,
    grad: bool, col_scale: FloatArray | None = None, collect: list[FloatArray] | None = None,
) -> tuple[float, FloatArray | None, FloatArray | None, int]:
    """Free run of every window: cost, and with ``grad`` ``J'J``, ``J'e``; guarded samples."""
    fw = _forward(prob, mdl, phi, win, sigma)
    if not grad:
        return fw.cost, None, None, fw.hits
    jtj, jte = _sensitivities(prob, mdl, fw, win, sigma, col_scale, collect)
    return fw.cost, jtj, jte, fw.hits


def fit_simulation(
    prob: SimulationProblem,
    n_mfs: tuple[int, ...],
    v0: FloatArray,
    theta0: FloatArray,
    *,
    shrink_target: FloatArray,
    lam: float,
    lw_min: float,
    max_iter: int = 20,
    tol: float = 1e-4,
    validation: Sequence[tuple[FloatArray, FloatArray]] = (),
    callback: Callable[[int, float, float | None], object] | None = None,
) -> SimFitResult:
    """Output-error LM from the start ``(v0, theta0)`` (scaled premises, (K, m) consequents).

    Parameters
    ----------
    prob : SimulationProblem
    n_mfs : tuple of int
    v0 : ndarray
        Premise vector on scaled regressors (the prediction-focus solution).
    theta0 : ndarray of shape (K, m)
        Consequents for the scaled regressors and original outputs.  The fit starts from
        ``(v0, theta0)`` or from ``(v0, shrink_target)`` (the ARX), whichever has the lower
        free-run cost.
    shrink_target : ndarray of shape (K, m)
        Consequent shrink target (the ARX repeated for every rule).
    lam : float
        Regularisation weight (the prediction fit's).
    lw_min : float
        Lower bound of the scaled log-widths.
    max_iter, tol : int, float
        Iterations at most; stop when an accepted step lowers the cost by less than ``tol``
        (relative).
    validation : sequence of (U, Y)
        Records whose windowed free-run cost picks the returned iterate (else the training cost).
    callback : callable, optional
        ``callback(iteration, cost, val_cost_or_None)``.
    """
    m = prob.records[0][1].shape[1]
    mdl = _Model(n_mfs, m)
    allY = np.vstack([y for _, y in prob.records])
    sigma = allY.std(axis=0)
    sigma = np.where(sigma > 0, sigma, 1.0)
    win = _Windows(prob.records, prob.max_lag, prob.window)
    vwin = _Windows(validation, prob.max_lag, prob.window) if validation else None
    n_prem = mdl.n_prem
    target = (shrink_target / sigma).T.ravel()
    # Parameters: premises, then the consequents of output j (divided by sigma_j) as a block.
    phi = np.concatenate([v0, (theta0 / sigma).T.ravel()])

    def unpack(ph: FloatArray) -> FloatArray:
        out = ph.copy()
        out[n_prem:] = (ph[n_prem:].reshape(m, mdl.K) * sigma[:, None]).ravel()
        return out

    col_scale = np.concatenate([np.ones(n_prem), np.repeat(sigma, mdl.K)])

    def cost_of(ph: FloatArray) -> tuple[float, _Forward]:
        fw = _forward(prob, mdl, unpack(ph), win, sigma)
        dth = ph[n_prem:] - target
        return fw.cost + 0.5 * lam * float(dth @ dth), fw

    def normal_eq(ph: FloatArray, fw: _Forward) -> tuple[FloatArray, FloatArray]:
        jtj, jte = _sensitivities(prob, mdl, fw, win, sigma, col_scale)
        jtj[n_prem:, n_prem:] += lam * np.eye(mdl.K * m)
        jte[n_prem:] -= lam * (ph[n_prem:] - target)
        return jtj, jte

    def val_cost(ph: FloatArray) -> float | None:
        if vwin is None:
            return None
        c, _, _, _ = _run(prob, mdl, unpack(ph), vwin, sigma, False)
        return c if math.isfinite(c) else math.inf

    # Start from the better (in free run) of the one-step solution and the ARX embedded in the
    # rule grid (every rule = the ARX: the same outputs as the ARX itself), so the fit never
    # ends worse on the training windows than the linear model it is compared with.
    phi_arx = np.concatenate([v0, target])
    cost, fw = cost_of(phi)
    c_arx, fw_arx = cost_of(phi_arx)
    if c_arx < cost:
        phi, cost, fw = phi_arx, c_arx, fw_arx
    jtj, jte = normal_eq(phi, fw)
    hist = [cost]
    vv = val_cost(phi)
    vhist = [] if vv is None else [vv]
    best = (vv if vv is not None else cost, phi, 0)
    if callback is not None:
        callback(0, cost, vv)
    mu, nu = -1.0, 2.0
    it = 0
    message = f"reached max_iter={max_iter}"
    while it < max_iter:
        assert jtj is not None and jte is not None
        diag = np.diag(jtj)
        scale = float(diag.max()) if diag.size and diag.max() > 0 else 1.0
        if mu < 0:
            mu = 1e-3 * scale
        accepted = False
        c_try = cost
        while mu <= _MU_MAX * scale:
            a = jtj + mu * np.eye(mdl.P)
            try:
                step = sla.cho_solve(sla.cho_factor(a, check_finite=False), jte,
                                     check_finite=False)
            except (np.linalg.LinAlgError, ValueError):
                step = np.linalg.lstsq(a, jte, rcond=None)[0]
            trial = phi + step
            trial[:n_prem] = project_premises(trial[:n_prem], n_mfs, lw_min)
            step = trial - phi
            predicted = 0.5 * float(step @ (mu * step + jte))
            if not np.any(step) or not predicted > 0:
                mu, nu = mu * nu, 2.0 * nu
                continue
            c_try, fw_try = cost_of(trial)
            if c_try < cost:
                rho = (cost - c_try) / predicted
                mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                mu, nu = max(mu, 1e-20 * scale), 2.0
                rel = (cost - c_try) / cost
                phi, fw = trial, fw_try
                accepted = True
                break
            mu, nu = mu * nu, 2.0 * nu
        it += 1
        if not accepted:
            message = "mu blew up: no step lowers the free-run cost (a local minimum)"
            hist.append(cost)
            break
        cost = c_try
        jtj, jte = normal_eq(phi, fw)
        hist.append(cost)
        vv = val_cost(phi)
        if vv is not None:
            vhist.append(vv)
        score = vv if vv is not None else cost
        if score < best[0]:
            best = (score, phi, it)
        if callback is not None:
            callback(it, cost, vv)
        if rel < tol:
            message = f"relative free-run cost reduction below tol={tol:g}"
            break
    phi_best = unpack(best[1])
    theta = phi_best[n_prem:].reshape(m, mdl.K).T
    return SimFitResult(
        v=phi_best[:n_prem].copy(), theta=np.ascontiguousarray(theta), n_iter=it,
        cost_history=hist, best_iter=best[2], message=message, val_history=vhist,
    )
