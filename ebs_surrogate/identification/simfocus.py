"""Simulation-focus (output-error) Levenberg-Marquardt training of a NARX CANFIS model.

Why
---
A NARX model is used in free run: its fed-back regressors are its own past predictions.  The
prediction-focus fit (:func:`.training.fit_canfis`) minimises the one-step error,
where the fed-back regressors are measured values; nothing there sees how errors propagate
through the recursion.  This module minimises the free-run error itself, as MATLAB's ``nlarx``
does with ``Focus = 'simulation'``.

The cost
--------
The records are cut into windows of at most ``window`` predicted samples.  Each window starts
from the *measured* history (inputs and outputs over ``max_lag`` samples before it) and is then
simulated in free run, guarded exactly as :class:`~..runtime.narx.FreeRun` guards it.  With
``e_j`` the free-run error of output ``j`` over all windows and ``sigma_j`` its standard
deviation in the training data::

    T(phi) = 0.5 sum_j ||e_j||^2 / sigma_j^2 + 0.5 lam sum_j ||theta_j - theta0_j||^2 / sigma_j^2

``phi`` holds every parameter: premises (centres and log-widths on [0, 1]-scaled regressors, as
in the prediction fit) and consequents ``theta``.  ``theta0`` is the consequent shrink target (the
linear ARX of the same regressors, repeated for every rule) and ``lam`` the regularisation weight
chosen for the prediction fit (see :mod:`.training`): the same penalty, so a rule
with little data stays close to the ARX in both fits.

The windowed free run and its forward sensitivities are in :mod:`.simwindows`.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from ..runtime.canfis import (
    FloatArray,
)
from .partition import project_premises
from .simwindows import (
    Forward,
    Part,
    SimulationProblem,
    WindowModel,
    Windows,
    forward_windows,
    run_windows,
    sensitivities,
)
from .stopping import sim_stop_message

__all__ = ["Part", "SimulationProblem", "SimFitResult", "fit_simulation", "windowed_costs"]

_MU_MAX = 1e12
#: The largest double: bounds the damping where ``_MU_MAX * scale`` overflows (a diagonal of
#: 1e300, as ``ridge=1e300`` gives), which left ``mu`` to grow to inf in a loop without end.
_FLOAT_MAX = sys.float_info.max
#: Initial damping over the largest diagonal entry of ``J'J``: Madsen, Nielsen & Tingleff's
#: ``tau = 1e-6`` for a start believed close to the optimum, as the one-step solution is (with
#: ``1e-3`` the first iterations are damped to a crawl: rho stays near 1 while mu falls by 3
#: per iteration, and 20 iterations end about where 12 do now).
_TAU = 1e-6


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
    kept_arx: bool = False
    #: The last accepted iterate (the lowest training cost), whatever picked ``best_iter``.
    v_last: FloatArray | None = None
    theta_last: FloatArray | None = None
    last_iter: int = 0


def _output_sigma(prob: SimulationProblem) -> FloatArray:
    """Standard deviation of each output over the training records (1 where constant)."""
    sigma = np.vstack([y for _, y in prob.records]).std(axis=0)
    return np.where(sigma > 0, sigma, 1.0)


def windowed_costs(
    prob: SimulationProblem,
    n_mfs: tuple[int, ...],
    v: FloatArray,
    thetas: Sequence[FloatArray],
    records: Sequence[tuple[FloatArray, FloatArray]],
) -> FloatArray:
    """Guarded free-run cost on each window of ``records`` of the models ``(v, theta)`` for
    every ``theta`` in ``thetas``: shape (len(thetas), windows), inf where not finite.

    The cost of :func:`fit_simulation` without the shrinkage term, with the same windows and
    output weights, on records the fit may not have seen.  The models share their premises, so
    one free run of the windows tiled once per model scores them all.
    """
    m = prob.records[0][1].shape[1]
    mdl = WindowModel(n_mfs, m)
    win = Windows(records, prob.max_lag, prob.window)
    stack = np.stack([np.asarray(t, dtype=np.float64) for t in thetas])  # (G, K, m)
    phi = np.concatenate([v, stack[0].T.ravel()])
    step = mdl.stepper_per_window(mdl.params(phi), stack, win.W)
    fw = forward_windows(prob, mdl, phi, win.tiled(len(thetas)), _output_sigma(prob), step)
    per = 0.5 * np.sum(fw.e * fw.e, axis=(1, 2)).reshape(len(thetas), win.W)
    return np.where(np.isfinite(per), per, np.inf)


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
        Records whose windowed free-run cost picks the returned iterate (else the training
        cost).  With them, the ARX embedded in the grid is one more candidate: it is returned
        when its validation cost is lower than every iterate's (``kept_arx``).
    callback : callable, optional
        ``callback(iteration, cost, val_cost_or_None)``.
    """
    m = prob.records[0][1].shape[1]
    mdl = WindowModel(n_mfs, m)
    sigma = _output_sigma(prob)
    win = Windows(prob.records, prob.max_lag, prob.window)
    vwin = Windows(validation, prob.max_lag, prob.window) if validation else None
    n_prem = mdl.n_prem
    target = (shrink_target / sigma).T.ravel()
    # Parameters: premises, then the consequents of output j (divided by sigma_j) as a block.
    phi = np.concatenate([v0, (theta0 / sigma).T.ravel()])

    def unpack(ph: FloatArray) -> FloatArray:
        out = ph.copy()
        out[n_prem:] = (ph[n_prem:].reshape(m, mdl.K) * sigma[:, None]).ravel()
        return out

    col_scale = np.concatenate([np.ones(n_prem), np.repeat(sigma, mdl.K)])

    def cost_of(ph: FloatArray) -> tuple[float, Forward]:
        fw = forward_windows(prob, mdl, unpack(ph), win, sigma)
        dth = ph[n_prem:] - target
        return fw.cost + 0.5 * lam * float(dth @ dth), fw

    def normal_eq(ph: FloatArray, fw: Forward) -> tuple[FloatArray, FloatArray]:
        jtj, jte = sensitivities(prob, mdl, fw, win, sigma, col_scale)
        jtj[n_prem:, n_prem:] += lam * np.eye(mdl.K * m)
        jte[n_prem:] -= lam * (ph[n_prem:] - target)
        return jtj, jte

    def val_cost(ph: FloatArray) -> float | None:
        if vwin is None:
            return None
        c, _, _, _ = run_windows(prob, mdl, unpack(ph), vwin, sigma, False)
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
    v_arx = val_cost(phi_arx) if phi is not phi_arx else None  # None without validation
    if callback is not None:
        callback(0, cost, vv)
    mu, nu = -1.0, 2.0
    it = last_it = 0
    message = sim_stop_message("max_iter", max_iter=max_iter)
    while it < max_iter:
        assert jtj is not None and jte is not None
        diag = np.diag(jtj)
        scale = float(diag.max()) if diag.size and diag.max() > 0 else 1.0
        if mu < 0:  # tau = 1e-6: the start (the one-step solution) is close to the optimum
            mu = _TAU * scale
        accepted = False
        c_try = cost
        while mu <= min(_MU_MAX * scale, _FLOAT_MAX):  # mu = inf ends it, also at scale 1e300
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
            message = sim_stop_message("mu")
            hist.append(cost)
            break
        cost, last_it = c_try, it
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
            message = sim_stop_message("tol", tol=tol)
            break
    if v_arx is not None and v_arx < best[0]:
        best = (v_arx, phi_arx, 0)
    kept_arx = best[1] is phi_arx
    phi_best, phi_last = unpack(best[1]), unpack(phi)
    return SimFitResult(
        v=phi_best[:n_prem].copy(), theta=_consequents(phi_best, n_prem, m, mdl.K), n_iter=it,
        cost_history=hist, best_iter=best[2], message=message, val_history=vhist,
        kept_arx=kept_arx, v_last=phi_last[:n_prem].copy(),
        theta_last=_consequents(phi_last, n_prem, m, mdl.K), last_iter=last_it,
    )


def _consequents(phi: FloatArray, n_prem: int, m: int, k: int) -> FloatArray:
    """The (K, m) consequents of a parameter vector (premises first, then output blocks)."""
    return np.ascontiguousarray(phi[n_prem:].reshape(m, k).T)
