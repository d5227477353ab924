"""The windowed, guarded free run of the simulation-focus fit and its forward sensitivities.

:class:`SimulationProblem` holds the NARX recursion and the training records;
:func:`forward_windows` runs every window at once (guarded as
:class:`ebs_surrogate.runtime.narx.FreeRun`), :func:`sensitivities` accumulates ``J'J`` and
``J'e`` (:mod:`.simfocus` runs the Levenberg-Marquardt iteration on them); the map and its
derivatives over many points at once are :class:`.windowmodel.WindowModel`'s.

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
value does not depend on ``phi``).  ``J'J`` and ``J'e`` are accumulated over blocks of whole
windows of about :data:`BLOCK_BYTES` of sensitivities, so memory stays bounded however long the
records are (:data:`WORKERS` blocks at a time, summed in block order); the Levenberg-Marquardt
step uses Nielsen's damping rule on ``J'J + mu I`` (Cholesky, with ``lstsq`` as a fall-back),
every trial scored by a free run of all windows.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..runtime.canfis import CanfisParams, FloatArray
from .windowmodel import WindowModel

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
        """The largest lag of any regressor of the terms."""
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

    def tiled(self, copies: int) -> Windows:
        """These windows ``copies`` times over (copy ``c`` is windows ``c W .. (c + 1) W - 1``)."""
        out = object.__new__(Windows)
        out.U = np.tile(self.U, (copies, 1, 1))
        out.Y = np.tile(self.Y, (copies, 1, 1))
        out.mask = np.tile(self.mask, (copies, 1))
        out.lag, out.L, out.W = self.lag, self.L, self.W * copies
        out.n_samples = self.n_samples * copies
        return out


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
    step: Callable[[FloatArray], FloatArray] | None = None,
) -> Forward:
    """Free run of every window (phi in model units): cost ``0.5 sum (e / sigma)^2``.

    ``step`` replaces the map of ``phi`` (``xs (W, d) -> outputs (W, m)``), e.g.
    :meth:`WindowModel.stepper_per_window`; ``phi`` still gives the recorded parameters.
    """
    p = mdl.params(phi)
    lag, L, W, m, d = win.lag, win.L, win.W, mdl.m, mdl.d
    yhat = win.Y.copy()  # history measured; predictions overwrite from `lag` on
    xlo, xhi = prob.guard_x
    ylo, yhi = prob.guard_y
    inv_span = 1.0 / prob.x_span
    xs_all = np.empty((W, L, d))
    xhit_all = np.empty((W, L, d), dtype=bool)
    yhit_all = np.empty((W, L, m), dtype=bool)
    if step is None:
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


#: Bytes of sensitivities processed at a time (a block of whole windows; windows are
#: independent).  The block bounds the memory of a long record; it is far larger than any
#: processor cache on purpose, so that the per-sample numpy calls of the recursion stay cheap
#: against their work (blocks of 1-16 MiB measured slower on the actuator benchmark).
BLOCK_BYTES = 64 << 20

#: Threads that compute blocks at once (numpy and BLAS release the GIL in the block's large
#: array operations).  The blocks and the order in which their shares are summed do not depend
#: on it, so neither does the result: the same model file on any number of cores.
WORKERS = 2


def sensitivities(
    prob: SimulationProblem, mdl: WindowModel, fw: Forward, win: Windows, sigma: FloatArray,
    col_scale: FloatArray | None = None, collect: list[FloatArray] | None = None,
) -> tuple[FloatArray, FloatArray]:
    """``J'J`` and ``J'e`` of the free run ``fw`` (forward sensitivities, module docstring).

    Windows are processed in blocks of about :data:`BLOCK_BYTES`: per block the derivatives of
    the map at every visited point in one vectorised pass, then the linear sensitivity recursion
    sample by sample, then the block's share of ``J'J`` and ``J'e``.  ``col_scale`` maps the
    sensitivities to the optimiser's parameters; ``collect`` (tests) receives the weighted
    residuals and Jacobian rows, ``[e | J]``, block by block in window order.
    """
    L, W, m, P, d = win.L, win.W, mdl.m, mdl.P, mdl.d
    inv_span = 1.0 / prob.x_span
    # Feedback paths: d x_t / d yhat_j(k - l) = gain / span_t for every output part (j, l).
    paths: dict[tuple[int, int], list[tuple[int, float]]] = {}
    for ti, parts in enumerate(prob.terms):
        for is_y, j, tlag, gain in parts:
            if is_y:
                paths.setdefault((j, tlag), []).append((ti, gain))
    plan = sorted(paths.items())
    # Rows of J: output j of every sample weighted by 1 / sigma_j, columns by col_scale.
    scale = (1.0 / sigma)[:, None] * (np.ones(P) if col_scale is None else col_scale)[None, :]
    per_block = max(1, BLOCK_BYTES // (L * m * P * 8))

    def block(w0: int) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        blk = slice(w0, min(W, w0 + per_block))
        Wb = blk.stop - w0
        # Time-major (L, Wb, ...): the recursion's per-sample slices are contiguous.
        xs = np.ascontiguousarray(fw.xs_all[blk].transpose(1, 0, 2)).reshape(L * Wb, d)
        _, dphi_flat, dx_flat = mdl.evaluate(fw.p, xs, True)
        assert dphi_flat is not None and dx_flat is not None
        S = dphi_flat.reshape(L, Wb, m, P)  # becomes the sensitivities, in place
        free = (~fw.xhit_all[blk] * inv_span).transpose(1, 0, 2)  # (L, Wb, d)
        dx = dx_flat.reshape(L, Wb, m, d) * free[:, :, None, :]
        coef = []
        for (j, tlag), tparts in plan:
            c = sum(gain * dx[:, :, :, ti] for ti, gain in tparts)  # (L, Wb, m)
            coef.append((j, tlag, np.asarray(c)[..., None]))
        keep = (~fw.yhit_all[blk] & win.mask[blk, :, None]).transpose(1, 0, 2)[..., None]
        for t in range(L):
            st = S[t]
            for j, tlag, c in coef:
                if t - tlag >= 0:
                    st += c[t] * S[t - tlag, :, j, None, :]
            st *= keep[t]
        S *= scale
        J = S.reshape(L * Wb * m, P)
        ev = np.ascontiguousarray(fw.e[blk].transpose(1, 0, 2)).reshape(L * Wb * m)
        rows_out = None
        if collect is not None:
            rows = np.repeat(win.mask[blk].T.reshape(-1), m)
            rows_out = np.hstack([ev[rows, None], J[rows]])
        return J.T @ J, J.T @ ev, rows_out

    jtj = np.zeros((P, P))
    jte = np.zeros(P)
    starts = range(0, W, per_block)
    with ThreadPoolExecutor(max_workers=min(WORKERS, len(starts))) as pool:
        for bj, be, rows_out in pool.map(block, starts):  # summed in block order
            jtj += bj
            jte += be
            if collect is not None:
                assert rows_out is not None
                collect.append(rows_out)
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

