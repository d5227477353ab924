"""Hybrid least-squares + Levenberg-Marquardt CANFIS training: the driver.

:func:`fit_canfis` checks its arguments (:mod:`.fitchecks`), fits the premises by
variable-projection Levenberg-Marquardt on the one-step error (:mod:`.varpro`, which also holds
the maths: the separable cost, Kaufman's Jacobian, the blocked QR and the shrinkage towards the
ARX chosen by GCV), and with a simulation problem continues on the free-run error
(:mod:`.simfocus`), with the shrinkage weight chosen on unseen data (:mod:`.ridgechoice`).

Focus
-----
``focus="prediction"`` (the paper's; the only one for static maps) minimises the one-step error.
``focus="simulation"`` (default when a :class:`.simfocus.SimulationProblem` is
given: a NARX structure with fed-back outputs) starts from the prediction solution and minimises
the free-run error by output-error LM (:mod:`.simfocus`). With several outputs, that start
weights each output's one-step error by ``1 / sigma_j`` (its standard deviation), as the
free-run cost does: the outputs share the premises, and with the plain sum of squares the
premises followed whichever output has the largest numbers, so the model depended on the units
(pressure in bar or Pa). The prediction focus keeps the paper's plain sum.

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
import sys
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from ..errors import ConvergenceWarning, DataError
from ..runtime.canfis import (
    CanfisParams,
    FloatArray,
    forward,
)
from .fitchecks import validate_fit_args
from .jacobians import premise_vector
from .partition import initial_premises, project_premises
from .ridgechoice import ridge_by_folds, ridge_on_validation
from .simfocus import SimulationProblem, fit_simulation
from .stopping import stop_message
from .varpro import (
    Point,
    Problem,
    arx_scaled,
    fit_arx,
    gcv_ridge,
    lm_factor,
    params_of,
    solve_point,
    to_original,
)

__all__ = ["FitResult", "fit_canfis", "fit_arx", "initial_premises", "gcv_ridge"]

_MU_MAX_REL = 1e12

#: Shrinkage weight (towards the ARX, in samples) of the premise fit when ``ridge`` is chosen at
#: the result (``"gcv"``, ``"holdout"``).  Not a regulariser: it gives the consequent least
#: squares one solution where the rules are nearly collinear (a flat MF, rules that see almost
#: no data).  Without it, which minimum-norm solution ``lstsq`` returns there depends on the
#: rounding of the BLAS kernel, and so does the whole LM path: on the sinc benchmark the same
#: code and data ended at 0.0081, 0.0100 and 0.0105 test RMSE on three OpenBLAS kernels of one
#: machine (0.0067 on another), and the paper preset's LM stopped after 2 of 60 iterations.
#: With it the three agree (0.0080) and the paper preset's LM runs on to a 0.16 % lower cost.
PREMISE_RIDGE = 1e-12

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
        ``T = 0.5 ||r||^2`` at the start and after every iteration (with the simulation focus
        and several outputs, ``r_j / sigma_j``: see the module docstring).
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
    ridge_scores : list of (float, float)
        With ``ridge="holdout"``: every shrinkage weight tried and the windowed free-run cost
        of the least-squares consequents it gives, on the validation records or summed over
        the cross-validation folds.
    kept_arx : bool
        The simulation stage returned the ARX embedded in the grid (every rule equal to it):
        no iterate had a lower free-run cost on the records that pick the iterate.
    last_params : CanfisParams or None
        Simulation focus: the last iterate (the lowest training cost), in original units, for
        a caller that rejects the picked one; None for the prediction focus.
    last_iter : int
        Its iteration.
    last_kept_start : bool
        ``kept_start`` had the last iterate been returned.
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
    ridge_scores: list[tuple[float, float]] = field(default_factory=list)
    kept_arx: bool = False
    last_params: CanfisParams | None = None
    last_iter: int = 0
    last_kept_start: bool = False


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
    sim_max_iter: int = 12,
    sim_validation: Sequence[tuple[FloatArray, FloatArray]] = (),
    sim_callback: Callback | None = None,
    folds: Any = None,
    ridge_below_gcv: bool = True,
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
    ridge : float, "gcv" or "holdout"
        Weight ``lam`` of the shrinkage ``0.5 lam sum_r ||theta_r - theta_ARX||^2`` of every
        rule's consequents towards the linear ARX (in the internally [0, 1]-scaled inputs);
        ``"gcv"`` (default) chooses it by generalised cross-validation, ``"holdout"`` (the
        simulation focus only) by the free-run cost on ``sim_validation`` (else by blocked
        cross-validation over ``folds``) of the least-squares consequents of each of GCV's
        choice and the other :data:`.ridgechoice.HOLDOUT_RIDGES` at the premises of the one-step fit
        (GCV's is kept unless the free run says otherwise by more than one standard error,
        :mod:`.ridgechoice`); ``0`` is plain least squares (module docstring).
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
    folds : array_like of int, shape (N,), optional
        With ``ridge="holdout"`` and no ``sim_validation``: the cross-validation fold
        (``0 .. F - 1``) of every row; each candidate weight is fitted without each fold and
        scored by the free run over that fold's rows (of ``simulation.records``, from their
        measured history).  Every fit after the choice uses every row (:mod:`.holdout`).
    ridge_below_gcv : bool
        With ``ridge="holdout"``: also try the weights below GCV's (default); False tries
        GCV's and the larger ones only (:func:`.ridgechoice.candidates`).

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
            folds=folds, ridge_below_gcv=ridge_below_gcv,
        )


def _output_weights(Y: FloatArray) -> FloatArray | None:
    """Each output's standard deviation (1 for a constant one), or None for a single output,
    whose cost a common scale does not change."""
    if Y.shape[1] < 2:
        return None
    sd = Y.std(axis=0)
    return np.where(sd > 0, sd, 1.0)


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
    folds: Any,
    ridge_below_gcv: bool,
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
    fold = None if folds is None else np.asarray(folds, dtype=np.int64)
    if ridge == "holdout" and (focus != "simulation" or (
            not sim_validation and (fold is None or fold.size == 0 or fold.min() < 0
                                    or fold.max() < 1))):
        raise DataError("`ridge='holdout'` needs the simulation focus and `sim_validation` "
                        "records or `folds` (at least two, every row in one) to choose on")
    Xa, Ya, nm, Xv, Yv = validate_fit_args(
        X, Y, n_mfs, X_val, Y_val, max_iter, tol, gtol, ridge, min_width_fraction
    )
    if fold is not None and fold.shape != (Xa.shape[0],):
        raise DataError(f"`folds` has shape {fold.shape}, expected ({Xa.shape[0]},)")
    n, d = Xa.shape
    lo = Xa.min(axis=0)
    span = Xa.max(axis=0) - lo
    Xs = (Xa - lo) / span
    Xvs = None if Xv is None else (Xv - lo) / span
    n_tot = sum(nm)
    lw_min = math.log(min_width_fraction)

    selecting = Xvs is not None or select is not None

    def val_rmse(pt: Point) -> float | None:
        if select is not None:
            score = float(select(to_original(nm, pt.v, pt.theta * unit, lo, span)))
            return score if math.isfinite(score) else math.inf
        if Xvs is None or Yv is None:
            return None
        e = forward(params_of(nm, pt.v, pt.theta * unit), Xvs) - Yv
        return math.sqrt(float(np.mean(e * e)))

    v0 = premise_vector(initial_premises(nm, np.zeros(d), np.ones(d)))
    v0[n_tot:] = np.maximum(v0[n_tot:], lw_min)
    arx = arx_scaled(Xs, Ya)  # (d + 1, m)
    target = np.tile(arx, (math.prod(nm), 1))  # every rule's consequents = the ARX
    Xt = np.ascontiguousarray(Xs.T)
    Z = None
    if ridge in ("gcv", "holdout"):
        sig = Ya.std(axis=0)
        Z = (Ya - Xs @ arx[:d] - arx[d]) / np.where(sig > 0, sig, 1.0)
        lam = PREMISE_RIDGE  # GCV (or the free run) picks the shrinkage at the result
    else:
        lam = float(ridge)
    prob = Problem(nm, Xt, np.ascontiguousarray(Ya.T), lam, target if lam > 0 else None)
    del Xs
    # the premise LM's problem: with several outputs and the simulation focus, each output in
    # units of its standard deviation (its consequents scale with it; module docstring)
    w = _output_weights(Ya) if focus == "simulation" else None
    lm_prob = prob if w is None else dataclasses.replace(
        prob, Yt=np.ascontiguousarray((Ya / w).T),
        target=None if prob.target is None else prob.target / w)
    unit = np.ones(Ya.shape[1]) if w is None else w
    pt, fac = solve_point(v0, lm_prob)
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
            status = 4
            message = stop_message(status)
            break
        r_j, qtr = lm_factor(pt, fac, lm_prob)
        del fac  # N-sized; the accepted trial brings its own
        grad = r_j.T @ qtr  # J' r
        col_norm = np.sqrt(np.einsum("ij,ij->j", r_j, r_j))
        free = grad.copy()
        free[n_tot:][(pt.v[n_tot:] <= lw_min) & (grad[n_tot:] > 0)] = 0.0
        r_norm = math.sqrt(2.0 * pt.cost)
        cosines = np.abs(free) / np.where(col_norm > 0, col_norm * r_norm, np.inf)
        if float(cosines.max()) < gtol:
            status = 1
            message = stop_message(status, gtol=gtol)
            break
        scale = float(np.max(col_norm**2)) if np.any(col_norm > 0) else 1.0
        if mu < 0:
            mu = 1e-3 * scale
        rhs = np.concatenate([-qtr, np.zeros(p)])
        new_pt: Point | None = None
        rel = 0.0
        while mu <= min(_MU_MAX_REL * scale, sys.float_info.max):  # ends at mu = inf
            step = np.linalg.lstsq(np.vstack([r_j, math.sqrt(mu) * np.eye(p)]), rhs,
                                   rcond=None)[0]
            v_try = project_premises(pt.v + step, nm, lw_min)
            step = v_try - pt.v
            predicted = 0.5 * float(step @ (mu * step - grad))
            if not np.any(step) or predicted <= 0:
                mu, nu = mu * nu, 2.0 * nu
                continue
            trial, trial_fac = solve_point(v_try, lm_prob)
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
            message = stop_message(status)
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
            status = 2
            message = stop_message(status, tol=tol)
            break
    if status == 0:
        message = stop_message(0, max_iter=max_iter)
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
    if w is not None:  # the consequents for the outputs in their own units
        best_pt = solve_point(best_pt.v, prob)[0]
    sim = None if simulation is None else dataclasses.replace(
        simulation, x_lo=lo, x_span=span, arx=arx)
    scores: list[tuple[float, float]] = []
    if Z is not None:
        # GCV at the fitted premises, then the consequents again with that shrinkage.
        lam = gcv_ridge(best_pt.v, nm, Xt, Z)
        del Z
        prob = dataclasses.replace(prob, ridge=lam, target=target)
        best_pt = solve_point(best_pt.v, prob)[0]
        if ridge == "holdout":
            assert sim is not None
            if sim_validation:
                lam, scores = ridge_on_validation(best_pt.v, lam, best_pt.theta, prob, sim,
                                                  sim_validation, below=ridge_below_gcv)
            else:
                assert fold is not None
                lam, scores = ridge_by_folds(best_pt.v, lam, prob, Ya, sim, fold,
                                             below=ridge_below_gcv)
            if lam != prob.ridge:
                prob = dataclasses.replace(prob, ridge=lam)
                best_pt = solve_point(best_pt.v, prob)[0]
    arx_params = to_original((1,) * d, premise_vector(initial_premises(
        (1,) * d, np.zeros(d), np.ones(d))), arx, lo, span)
    if focus == "prediction" or simulation is None:
        return FitResult(
            params=to_original(nm, best_pt.v, best_pt.theta, lo, span), success=status > 0,
            status=status, message=message, n_iter=it, cost_history=cost_hist,
            val_history=val_hist, best_iter=best_iter, focus=focus, ridge=lam, arx=arx_params,
            kept_start=it > 0 and best_iter == 0,
        )
    assert sim is not None
    res = fit_simulation(
        sim, nm, best_pt.v, best_pt.theta, shrink_target=target, lam=lam, lw_min=lw_min,
        max_iter=sim_max_iter, validation=sim_validation, callback=sim_callback,
    )
    return FitResult(
        params=to_original(nm, res.v, res.theta, lo, span), success=True, status=status,
        message=message, n_iter=it, cost_history=cost_hist, val_history=res.val_history,
        best_iter=res.best_iter, sim_cost_history=res.cost_history, sim_message=res.message,
        focus=focus, ridge=lam, arx=arx_params,
        kept_start=(it + res.n_iter > 0 and best_iter == 0 and res.best_iter == 0
                    and not res.kept_arx),
        ridge_scores=scores, kept_arx=res.kept_arx,
        last_params=(None if res.v_last is None or res.theta_last is None else
                     to_original(nm, res.v_last, res.theta_last, lo, span)),
        last_iter=res.last_iter,
        last_kept_start=it + res.n_iter > 0 and best_iter == 0 and res.last_iter == 0,
    )
