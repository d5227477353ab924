"""The windowed, guarded free run of the simulation-focus fit and its forward sensitivities.

:class:`SimulationProblem` holds the NARX recursion and the training records;
:func:`forward_windows` runs every window at once (guarded as
:class:`ebs_surrogate.runtime.narx.FreeRun`), :func:`sensitivities` accumulates ``J'J`` and
``J'e`` (:mod:`.simfocus` runs the Levenberg-Marquardt iteration on them).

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

__all__ = ["Part", "BoolArray", "SimulationProblem", "Windows", "WindowModel", "Gather", "Forward",
           "forward_windows", "sensitivities", "run_windows"]

#: ``(is_output, column, lag, gain)``: one part of a regressor term.
Part = tuple[bool, int, int, float]
BoolArray = NDArray[np.bool_]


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
        :func:`.training.fit_canfis` from the training range).
    arx : ndarray of shape (d + 1, m), optional
        The ARX of the same regressors on scaled regressors (set by ``fit_canfis``): it
        predicts the fed-back outputs while a state term is outside its bounds, as in
        :class:`ebs_surrogate.runtime.narx.FreeRun`.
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


class Windows:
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


class WindowModel:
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


class Gather:
    """The regressors of predicted sample ``t`` of every window, ``x(t) = xu[:, t] + ...``.

    The input parts of every term are summed once for all samples (``xu``, shape (W, L, d));
    per sample only the fed-back parts are gathered, ``yhat[:, lag + t - l_p, j_p]``, and mixed
    into the terms by one small matrix ``G`` (parts x terms, the gains).
    """

    def __init__(self, prob: SimulationProblem, win: Windows) -> None:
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
class Forward:
    """One guarded free run of every window (what the sensitivity pass reuses)."""

    p: CanfisParams
    cost: float
    hits: int
    e: FloatArray  # (W, L, m) weighted residuals, zero outside the mask
    xs_all: FloatArray  # (W, L, d) scaled (guarded) regressors
    xhit_all: BoolArray  # (W, L, d) where the guard bounded a regressor
    yhit_all: BoolArray  # (W, L, m) where the guard bounded an output


def forward_windows(
    prob: SimulationProblem, mdl: WindowModel, phi: FloatArray, win: Windows, sigma: FloatArray,
) -> Forward:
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
    gather = Gather(prob, win)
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
    return Forward(p, cost, hits, e, xs_all, xhit_all, yhit_all)


def sensitivities(
    prob: SimulationProblem, mdl: WindowModel, fw: Forward, win: Windows, sigma: FloatArray,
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


def run_windows(
    prob: SimulationProblem, mdl: WindowModel, phi: FloatArray, win: Windows, sigma: FloatArray,
    grad: bool, col_scale: FloatArray | None = None, collect: list[FloatArray] | None = None,
) -> tuple[float, FloatArray | None, FloatArray | None, int]:
    """Free run of every window: cost, and with ``grad`` ``J'J``, ``J'e``; guarded samples."""
    fw = forward_windows(prob, mdl, phi, win, sigma)
    if not grad:
        return fw.cost, None, None, fw.hits
    jtj, jte = sensitivities(prob, mdl, fw, win, sigma, col_scale, collect)
    return fw.cost, jtj, jte, fw.hits

