"""Choosing the shrinkage weight of the simulation focus on data the fit did not see.

GCV (:func:`.varpro.gcv_ridge`) judges the weight by one-step errors on the training data; a
model used in free run can need more shrinkage than that (the rules in sparse corners of the
regressor box keep local dynamics fitted to a handful of samples), or less (on noisy records
GCV can pull every rule to the ARX, whose free run is poor).  With ``ridge="holdout"``,
:func:`.training.fit_canfis` therefore scores GCV's weight and every other weight of
:data:`HOLDOUT_RIDGES` (:func:`candidates`) by the guarded, windowed free run of each
candidate's least-squares consequents (at the premises of the one-step fit) on unseen data:
the validation records (:func:`ridge_on_validation`), or else the folds of a blocked
cross-validation of the training records (:func:`ridge_by_folds`, folds from
:mod:`.holdout`).  :func:`pick_ridge` keeps GCV's weight unless another is better by more
than one standard error.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from ..runtime.canfis import FloatArray
from .blockqr import r_factor
from .holdout import held_records
from .simfocus import SimulationProblem, windowed_costs
from .varpro import Problem, arx_scaled, solve_point

__all__ = ["HOLDOUT_RIDGES", "candidates", "pick_ridge", "ridge_on_validation", "ridge_by_folds"]

#: Shrinkage weights (in samples, see :mod:`.varpro`) tried besides GCV's choice: from a prior
#: worth a hundred-millionth of a sample to one worth ten thousand.
HOLDOUT_RIDGES = (1e-8, 1e-6, 1e-4, 1e-2, 1.0, 1e2, 1e4)


def candidates(lam_gcv: float, below: bool = True) -> list[float]:
    """GCV's weight, then every other weight of :data:`HOLDOUT_RIDGES`, ascending.

    Both sides of GCV's weight are tried.  More shrinkage pulls sparsely seen rules towards the
    ARX (which never runs away); less lets the rules leave an ARX that noise has biased: on a
    simulated Bouc-Wen oscillator (``benchmarks/systems_more.py``, seed 0, lags 1 and 2) GCV
    chose 9.4e3 (48 % free-run fit on the test record; the larger candidates only, 1e4: 48 %),
    where the weight of 1 this rule picks gives 79 %.  With ``below=False`` only the larger
    weights (what :func:`.identify.train_model` falls back to when the model trained with a
    smaller weight runs away on a training record).
    """
    return [lam_gcv, *(lam for lam in HOLDOUT_RIDGES
                       if lam != lam_gcv and (below or lam > lam_gcv))]


def pick_ridge(
    cands: list[float], lam_gcv: float, costs: list[FloatArray],
) -> tuple[float, list[tuple[float, float]]]:
    """GCV's weight, unless a candidate's free run is better by more than one standard error.

    ``costs[i]`` holds candidate ``cands[i]``'s cost on every unseen window.  With ``d`` the
    per-window differences between GCV's weight and the candidate of the lowest total, GCV's is
    kept unless ``sum(d) > sqrt(n) std(d)`` (the paired one-standard-error rule: a total based
    on a few windows, each dominated by what happens in it, is a noisy estimate, and GCV's
    choice is the default that needs evidence to be overturned).  Returns the weight and every
    candidate's total.
    """
    totals = [float(np.sum(c)) for c in costs]
    scores = list(zip(cands, totals, strict=True))
    best = min(range(len(cands)), key=lambda i: totals[i])
    g = cands.index(lam_gcv)
    if best == g or not math.isfinite(totals[best]):
        return lam_gcv, scores
    if not math.isfinite(totals[g]):
        return cands[best], scores
    d = costs[g] - costs[best]
    se = math.sqrt(d.size) * float(np.std(d, ddof=1)) if d.size > 1 else math.inf
    return (cands[best] if float(np.sum(d)) > se else lam_gcv), scores


def ridge_on_validation(
    v: FloatArray, lam_gcv: float, theta_gcv: FloatArray, prob: Problem,
    sim: SimulationProblem, records: Sequence[tuple[FloatArray, FloatArray]],
    below: bool = True,
) -> tuple[float, list[tuple[float, float]]]:
    """The weight chosen (:func:`pick_ridge`) by the windowed free-run cost on the validation
    ``records`` of each candidate's least-squares consequents at ``v`` (all training rows;
    ``theta_gcv`` is GCV's, already solved); ``below``: see :func:`candidates`."""
    cands = candidates(lam_gcv, below)
    thetas = [theta_gcv] + [solve_point(v, dataclasses.replace(prob, ridge=lam))[0].theta
                            for lam in cands[1:]]
    return pick_ridge(cands, lam_gcv, list(windowed_costs(sim, prob.n_mfs, v, thetas, records)))


def ridge_by_folds(
    v: FloatArray, lam_gcv: float, prob: Problem, Ya: FloatArray, sim: SimulationProblem,
    fold: np.ndarray, below: bool = True,
) -> tuple[float, list[tuple[float, float]]]:
    """Blocked cross-validation of the candidate weights at premises ``v`` (:mod:`.holdout`).

    For every fold, everything a candidate is made of -- its least-squares consequents, the
    ARX they are pulled towards and that takes over outside the state bounds -- comes from the
    other folds' rows; the score is the sum over the folds of the windowed free-run cost of the
    fold's blocks.  The design matrix is factorised once per fold (``R`` of its rows of
    ``[M | Y]``); a candidate then costs one small QR of the other folds' factors stacked.
    ``below``: see :func:`candidates`.
    """
    cands = candidates(lam_gcv, below)
    if len(cands) == 1:
        return lam_gcv, []
    k, m = prob.n_cons, prob.Yt.shape[0]
    rcond = max(prob.Xt.shape[1], k) * np.finfo(np.float64).eps
    n_folds = int(fold.max()) + 1
    rows = [fold == f for f in range(n_folds)]
    r_of = [solve_point(v, dataclasses.replace(
        prob, Xt=np.ascontiguousarray(prob.Xt[:, sel]), Yt=np.ascontiguousarray(prob.Yt[:, sel]),
        ridge=0.0, target=None))[1].r for sel in rows]
    costs: list[list[FloatArray]] = [[] for _ in cands]
    for f, sel in enumerate(rows):
        arx_f = arx_scaled(prob.Xt[:, ~sel].T, Ya[~sel])
        target_f = np.tile(arx_f, (k // arx_f.shape[0], 1))
        sim_f = dataclasses.replace(sim, arx=arx_f)
        held = held_records(sim.records, sim.max_lag, sel)
        others = [r_of[g] for g in range(n_folds) if g != f]
        thetas: list[FloatArray] = []
        for lam in cands:
            ridge_rows = np.hstack([math.sqrt(lam) * np.eye(k), math.sqrt(lam) * target_f])
            r = r_factor(np.vstack(others + [ridge_rows]))
            thetas.append(np.asarray(np.linalg.lstsq(r[:k, :k], r[:k, k:k + m], rcond=rcond)[0],
                                     dtype=np.float64))
        for i, c in enumerate(windowed_costs(sim_f, prob.n_mfs, v, thetas, held)):
            costs[i].append(c)
    return pick_ridge(cands, lam_gcv, [np.concatenate(c) for c in costs])
