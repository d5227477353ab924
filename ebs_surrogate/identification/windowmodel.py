"""CANFIS maths on scaled regressors, vectorised over the windows of the simulation focus.

:class:`WindowModel` evaluates the map for many regressor vectors at once (the free run of
:mod:`.simwindows` steps every window together) and, for the sensitivities, its derivatives
with respect to the parameters and the regressors.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..runtime.canfis import CanfisParams, FloatArray, _rule_mf_indicator
from .jacobians import premises_from_vector

__all__ = ["WindowModel"]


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
        self.sel = _rule_mf_indicator(n_mfs)  # (R, sum n_i)
        self.half_sel_t = -0.5 * self.sel.T  # z^2 (W, sum n_i) @ this = log firing (W, R)
        self.mf_term = np.repeat(np.arange(self.d), n_mfs)  # the term of every MF
        self.mf_term_ind = (self.mf_term[:, None] == np.arange(self.d)[None, :]).astype(float)

    def params(self, phi: FloatArray) -> CanfisParams:
        """The CANFIS parameters of ``phi``: the premise vector, then the consequents of
        each output in turn."""
        prem = premises_from_vector(self.n_mfs, phi[: self.n_prem])
        theta = phi[self.n_prem :].reshape(self.m, self.K).T  # (K, m)
        cons = theta.reshape(self.R, self.d + 1, self.m)
        return CanfisParams(prem.n_mfs, prem.centers, prem.log_widths, cons)

    @staticmethod
    def _mf_constants(p: CanfisParams) -> tuple[FloatArray, FloatArray]:
        """Centres and ``1 / s`` of every MF, shape (1, sum n_i)."""
        return (np.concatenate(p.centers)[None, :],
                np.exp(-np.concatenate(p.log_widths))[None, :])

    def _firing(self, cen: FloatArray, inv_s: FloatArray, xs: FloatArray
                ) -> tuple[FloatArray, FloatArray]:
        """Normalised firing ``w`` (W, R) and ``z = (x - c) / s`` (W, sum n_i).

        ``log w_r = -0.5 sum_i z_{i, k_i(r)}^2`` is one product with the rule-MF indicator.
        """
        z = (xs[:, self.mf_term] - cen) * inv_s
        logw = (z * z) @ self.half_sel_t
        logw -= logw.max(axis=1, keepdims=True)
        w = np.exp(logw)
        w /= w.sum(axis=1, keepdims=True)
        return w, z

    def _local_outputs(self, p: CanfisParams) -> Callable[[FloatArray], FloatArray]:
        """``xs (W, d) -> c (W, m, R)``: every rule's local linear model at every point."""
        d, m, R = self.d, self.m, self.R
        theta = p.consequents  # (R, d+1, m)
        tx = theta[:, :d, :].transpose(1, 2, 0).reshape(d, m * R)  # (d, m R)
        tc = theta[:, d, :].T.reshape(1, m * R)
        return lambda xs: (xs @ tx + tc).reshape(xs.shape[0], m, R)

    def stepper(self, p: CanfisParams) -> Callable[[FloatArray], FloatArray]:
        """A lean ``xs (W, d) -> outputs (W, m)`` for the free-run loop (constants folded)."""
        cen, inv_s = self._mf_constants(p)
        local = self._local_outputs(p)

        def run(xs: FloatArray) -> FloatArray:
            w, _ = self._firing(cen, inv_s, xs)
            # einsum measured faster here than a batched matmul or a product and sum
            # (29 against 52 and 61 us for 200 windows, 2 outputs, 16 rules).
            return np.einsum("wjr,wr->wj", local(xs), w)

        return run

    def stepper_per_window(
        self, p: CanfisParams, thetas: FloatArray, group: int,
    ) -> Callable[[FloatArray], FloatArray]:
        """:meth:`stepper` with the premises of ``p`` and consequents per group of windows.

        ``thetas`` (G, K, m) holds ``G`` consequent sets (in :meth:`params`' (K, m) layout);
        window ``w`` uses set ``w // group``.  One free run then scores ``G`` models that share
        their premises (the candidates of :mod:`.ridgechoice`).
        """
        d, m, R = self.d, self.m, self.R
        cen, inv_s = self._mf_constants(p)
        th = thetas.reshape(-1, R, d + 1, m)
        tx = np.repeat(th[:, :, :d, :].transpose(0, 2, 3, 1).reshape(-1, d, m * R), group, axis=0)
        tc = np.repeat(th[:, :, d, :].transpose(0, 2, 1).reshape(-1, m * R), group, axis=0)

        def run(xs: FloatArray) -> FloatArray:
            w, _ = self._firing(cen, inv_s, xs)
            local = (np.einsum("wd,wdk->wk", xs, tx) + tc).reshape(xs.shape[0], m, R)
            return np.einsum("wjr,wr->wj", local, w)

        return run

    def evaluate(
        self, p: CanfisParams, xs: FloatArray, grad: bool
    ) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
        """Outputs (W, m); with ``grad`` also d out / d phi (W, m, P) and d out / d xs (W, m, d).

        With ``S_ikj = sum_{r: k_i(r) = k} w_r (C_rj - out_j)`` (the bracket of
        :func:`ebs_surrogate.identification.jacobians.output_jacobian`): d out_j / d c_ik =
        ``S_ikj z_ik / s_ik``, d out_j / d log s_ik = ``S_ikj z_ik^2``, and the firing's share of
        d out_j / d x_i is ``-sum_k S_ikj z_ik / s_ik`` (minus the centre derivatives).
        """
        W = xs.shape[0]
        d, m, R, n_tot = self.d, self.m, self.R, self.n_prem // 2
        cen, inv_s = self._mf_constants(p)
        w, z = self._firing(cen, inv_s, xs)
        theta = p.consequents  # (R, d+1, m)
        wc = self._local_outputs(p)(xs) * w[:, None, :]
        out = wc.sum(axis=2)
        if not grad:
            return out, None, None
        dphi = np.zeros((W, m, self.P))
        bracket = (wc.reshape(W * m, R) @ self.sel).reshape(W, m, n_tot)
        bracket -= out[:, :, None] * (w @ self.sel)[:, None, :]
        centre = dphi[:, :, :n_tot]
        np.multiply(bracket, (z * inv_s)[:, None, :], out=centre)
        np.multiply(bracket, (z * z)[:, None, :], out=dphi[:, :, n_tot : 2 * n_tot])
        mrow = np.empty((W, R, d + 1))
        np.multiply(w[:, :, None], xs[:, None, :], out=mrow[:, :, :d])
        mrow[:, :, d] = w
        mrow2 = mrow.reshape(W, self.K)
        for j in range(m):
            off = self.n_prem + j * self.K
            dphi[:, j, off : off + self.K] = mrow2
        # d out_j / d x_i = sum_r w_r p_rij (local models) - sum_k S_ikj z_ik / s_ik (firing).
        dx = (w @ theta[:, :d, :].transpose(0, 2, 1).reshape(R, m * d)).reshape(W, m, d)
        dx -= (centre.reshape(W * m, n_tot) @ self.mf_term_ind).reshape(W, m, d)
        return out, dphi, dx
