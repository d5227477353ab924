"""Identify a model from datasets: the job behind ``train``.

Scoring (the ``evaluate`` job, the metrics and verdicts stored in a model file) is in
:mod:`.evaluation`; the ``--mfs auto`` search in :mod:`.mfs_search`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import __version__
from ..data import Dataset, require_signals
from ..data.house_units import to_units
from ..data.resampling import time_unit_hint
from ..errors import DataError
from ..runtime.canfis import CanfisParams
from ..runtime.document import SAMPLE_TIME_RANGE
from ..runtime.narx import NarxModel, NarxStructure
from ..units import distinct
from .evaluation import evaluate_model, free_run_score, json_safe
from .fitchecks import check_size, n_parameters
from .freerun import free_run_guarded
from .holdout import MIN_BLOCK_LAGS, N_FOLDS, block_folds
from .limits import check_floor_outputs, fit_limits
from .mfs_default import MIN_COVERAGE, term_coverage
from .regressors import stack_matrices
from .simfocus import SimulationProblem
from .training import FitResult, fit_canfis

__all__ = [
    "TrainingSettings",
    "train_model",
    "placeholder_params",
    "simulation_problem",
]


@dataclass(frozen=True)
class TrainingSettings:
    """Hyper-parameters of one identification run.

    Parameters
    ----------
    n_mfs : tuple of int
        Membership functions per regressor term.
    max_iter : int, optional
        Levenberg-Marquardt iterations at most of the prediction-focus fit; default 60, or 15
        when it is only the start of the simulation focus.
    ridge : float, "auto" or "gcv"
        Shrinkage of every rule towards the ARX
        (:func:`ebs_surrogate.identification.training.fit_canfis`).  ``"auto"`` (default):
        with the simulation focus, chosen by the free run on data the fit does not see (the
        validation records, else blocked five-fold cross-validation of the training records,
        :mod:`.ridgechoice`); with the prediction focus, ``"gcv"``: generalised
        cross-validation.
    focus : {"simulation", "prediction"}, optional
        What training minimises; default ``"simulation"`` for structures with fed-back outputs,
        ``"prediction"`` (the only one there is) for static maps.
    sim_max_iter : int
        Output-error LM iterations at most (simulation focus).
    window : int
        Samples per free-run window of the simulation focus.
    floors : bool or tuple of str
        Output floors (:mod:`.limits`) of a NARX model: ``True`` (default) estimates one for
        every output that no term feeds back (a floor changes that output alone); a tuple names
        the outputs to estimate one for, fed back or not (a floor on a fed-back output is a
        claim about the plant -- a saturation it is driven into, such as a cavitating
        chamber's pressure -- which the actuator preset makes for its pressure; the held value
        is fed back); ``False`` or ``()`` leaves every output without.
    """

    n_mfs: tuple[int, ...]
    max_iter: int | None = None
    ridge: float | str = "auto"
    focus: str | None = None
    sim_max_iter: int = 12
    window: int = 500
    floors: bool | tuple[str, ...] = True

    def resolved_max_iter(self, structure: NarxStructure) -> int:
        """LM iterations of the one-step fit for ``structure``."""
        if self.max_iter is not None:
            return self.max_iter
        return 15 if self.resolved_focus(structure) == "simulation" else 60

    def resolved_focus(self, structure: NarxStructure) -> str:
        """The focus used for ``structure`` (a static map has only the prediction focus)."""
        if self.focus not in (None, "simulation", "prediction"):
            raise DataError(f"`focus` must be 'simulation' or 'prediction', got {self.focus!r}")
        if not structure.feeds_back:
            return "prediction"
        return self.focus or "simulation"

    def resolved_ridge(self, structure: NarxStructure) -> float | str:
        """``ridge`` with ``"auto"`` resolved: ``"holdout"`` or ``"gcv"`` (see the class)."""
        if self.ridge != "auto":
            return self.ridge
        return "holdout" if self.resolved_focus(structure) == "simulation" else "gcv"

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form, stored in the model file's provenance."""
        return {"n_mfs": list(self.n_mfs), "max_iter": self.max_iter, "ridge": self.ridge,
                "focus": self.focus, "sim_max_iter": self.sim_max_iter, "window": self.window,
                "floors": self.floors if isinstance(self.floors, bool) else list(self.floors)}


def sparse_term_verdicts(X: np.ndarray, n_mfs: Sequence[int], names: Sequence[str]
                         ) -> list[str]:
    """Verdicts on the terms with more than one MF whose training values leave most of their
    range empty (:data:`~.mfs_default.MIN_COVERAGE` of :data:`~.mfs_default.COVERAGE_BINS` bins).

    Between a few levels the partition and the consequents are fitted to no data: a free run
    that visits the gaps (a held input at a level no record holds) can swing from one guard
    bound to the other while every regressor stays inside its training range.
    """
    out = []
    coverage = term_coverage(X)
    for j, (name, n) in enumerate(zip(names, n_mfs, strict=True)):
        filled = float(coverage[j])
        if n >= 2 and filled < MIN_COVERAGE:
            levels = np.unique(X[:, j]).size
            out.append(f"the training records fill only {100 * filled:.0f} % of the range of "
                       f"`{name}` ({levels} distinct values), which has {n} MFs: between the "
                       "values they hold the model is fitted to no data and may swing to its "
                       "guard bounds there; record more levels of it, or give it 1 MF")
    return out


def _limits_and_scores(
    model: NarxModel, datasets: Sequence[Dataset], settings: TrainingSettings
) -> tuple[NarxModel, list[dict[str, Any]]]:
    """``model`` with the output limits its free runs on ``datasets`` show, and its scores there.
    """
    runs = [free_run_guarded(model, d) for d in datasets]
    if settings.floors:  # True, or a non-empty tuple of names
        named = None if settings.floors is True else tuple(settings.floors)
        limits, runs = fit_limits(model, datasets, runs, outputs=named)
        if limits is not None:
            model = dataclasses.replace(model, output_limits=limits)
    return model, [evaluate_model(model, d, run=r) for d, r in zip(datasets, runs, strict=True)]


def _unless_it_runs_away(
    model: NarxModel, training: list[dict[str, Any]], result: FitResult, shell: NarxModel,
    datasets: Sequence[Dataset], settings: TrainingSettings,
) -> tuple[NarxModel, list[dict[str, Any]], FitResult, dict[str, Any] | None]:
    """The simulation focus's last iterate instead of the validation records' pick, when the
    pick's free run runs away on a training record and the last iterate's does not.

    The validation records choose among the iterates by their windowed free-run cost; a record
    that lacks what the training records hold (panic stops, steps) can prefer an iterate that
    runs away on exactly that.  Returns the model, its training scores, the fit result
    (``params``, ``best_iter``, ``kept_arx`` and ``kept_start`` of the model kept) and what was
    rejected (None when the pick is kept).
    """
    ran_away = [rec["data"] for rec in training if rec["diverged"]]
    if (not ran_away or result.last_params is None
            or (result.best_iter == result.last_iter and not result.kept_arx)):
        return model, training, result, None
    last, last_training = _limits_and_scores(
        dataclasses.replace(shell, params=result.last_params, arx=result.arx), datasets,
        settings)
    if any(rec["diverged"] for rec in last_training):
        return model, training, result, None
    rejected = {"iteration": "ARX" if result.kept_arx else result.best_iter,
                "runs_away_on": ran_away}
    result = dataclasses.replace(result, params=result.last_params, best_iter=result.last_iter,
                                 kept_arx=False, kept_start=result.last_kept_start)
    return last, last_training, result, rejected


def _less_shrinkage_ran_away(ridge: float | str, result: FitResult,
                             training: list[dict[str, Any]]) -> dict[str, Any] | None:
    """What to report when the weight chosen on unseen data is below GCV's and the model
    trained with it runs away on a training record: then the fit is made again with GCV's
    weight and the larger ones as the only candidates (``kept``: the weight of that fit).

    Less shrinkage than GCV's lets the rules leave an ARX that noise has biased (a far better
    free run on some noisy records), but the rules seen least are then least constrained; the
    choice scores the least-squares consequents before the output-error fit and cannot see a
    runaway that fit makes.  None when the chosen weight is kept.
    """
    if ridge != "holdout" or not result.ridge_scores:
        return None
    lam_gcv = float(result.ridge_scores[0][0])  # the candidates start with GCV's weight
    ran_away = [rec["data"] for rec in training if rec["diverged"]]
    if not (result.ridge < lam_gcv and ran_away):
        return None
    return {"chosen": float(result.ridge), "gcv": lam_gcv, "runs_away_on": ran_away}


def _data_hash(datasets: Sequence[Dataset], names: Sequence[str]) -> str:
    digest = hashlib.sha256()
    for ds in datasets:
        digest.update(np.ascontiguousarray(ds.time).tobytes())
        for n in names:
            digest.update(n.encode())
            digest.update(np.ascontiguousarray(ds[n]).tobytes())
    return digest.hexdigest()


def _check_terms_vary(X: np.ndarray, structure: NarxStructure,
                      datasets: Sequence[Dataset]) -> None:
    """Refuse an output, or a regressor term, that is constant over the training data (nothing
    to identify; no range to partition), naming it and the files."""
    if not X.shape[0]:
        return  # too short for the lags: the size checks name it
    for name in structure.outputs:  # before its fed-back terms: the output is the cause
        first = datasets[0][name][0]
        if all(np.all(d[name] == first) for d in datasets):
            files = ", ".join(d.name or "the data" for d in datasets)
            raise DataError(
                f"{files}: output {name} is constant ({float(first):g}) over the training "
                "data; there is nothing to identify (train on data in which it varies)"
            )
    span = X.max(axis=0) - X.min(axis=0)
    for i, term in enumerate(structure.term_names()):
        if not span[i] > 0:
            files = ", ".join(d.name or "the data" for d in datasets)
            raise DataError(
                f"{files}: regressor term {term} is constant ({float(X[0, i]):g}) over the "
                "training data; leave its signal out or train on data in which it varies"
            )


def placeholder_params(structure: NarxStructure, n_mfs: Sequence[int]) -> CanfisParams:
    """Zero parameters of the right shapes (the model shell the free-run selector fills in).

    Parameters
    ----------
    structure : NarxStructure
        Regressor terms and outputs.
    n_mfs : sequence of int
        Membership functions per term.
    """
    d, m = len(structure.terms), len(structure.outputs)
    rules = int(np.prod(n_mfs))
    return CanfisParams(
        tuple(int(n) for n in n_mfs),
        tuple(np.linspace(0.0, 1.0, int(n)) for n in n_mfs),
        tuple(np.zeros(int(n)) for n in n_mfs),
        np.zeros((rules, d + 1, m)),
    )


def simulation_problem(
    structure: NarxStructure,
    datasets: Sequence[Dataset],
    guard: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    window: int,
) -> SimulationProblem:
    """The output-error problem of ``structure`` on ``datasets`` (see :mod:`.simfocus`)."""
    st = structure
    terms = tuple(
        tuple(
            (sig in st.outputs,
             st.outputs.index(sig) if sig in st.outputs else st.inputs.index(sig),
             int(lag), float(gain))
            for sig, lag, gain in t.parts()
        )
        for t in st.terms
    )
    records = tuple((ds.matrix(st.inputs), ds.matrix(st.outputs)) for ds in datasets)
    return SimulationProblem(terms=terms, records=records, guard_x=(guard[0], guard[1]),
                             guard_y=(guard[2], guard[3]), window=int(window))


def train_model(
    datasets: Sequence[Dataset],
    structure: NarxStructure,
    settings: TrainingSettings,
    *,
    name: str,
    validation: Sequence[Dataset] = (),
    callback: Callable[[int, float, float | None], None] | None = None,
    description: str = "",
    sim_callback: Callable[[int, float, float | None], None] | None = None,
) -> tuple[NarxModel, FitResult]:
    """Identify a CANFIS model of ``structure`` from ``datasets``.

    Consequents by least squares with shrinkage towards the ARX, antecedents by
    Levenberg-Marquardt (:func:`ebs_surrogate.identification.training.fit_canfis`).  With
    fed-back outputs the default focus is the free run (simulation focus, started from the
    one-step solution); ``validation`` records then pick the iterate with the lowest windowed
    free-run error.  With the prediction focus a NARX model keeps the iterate with the lowest
    free-run error on ``validation`` (else the training records). A static map is fitted for the
    one-step error (the paper's method), with ``validation`` picking the iterate of the best
    one-step validation error. A NARX model's outputs then get the output limits
    :func:`~.limits.fit_limits` finds on the training records (a saturation,
    e.g. a pressure that cannot fall below its cavitation pressure). Free-run and one-step
    metrics, beside those of the linear ARX of the same regressors, on every training and
    validation record go into the model's ``metrics``, with plain-language ``verdicts``.

    Raises
    ------
    DataError
        If the records lack a signal, differ in sample time, ``n_mfs`` does not match, a
        regressor term is constant over them, or the model would be too large to train.
    """
    if not datasets:
        raise DataError("`datasets`: at least one training record is needed")
    # Every record in the units of the first (a declared unit of another power of ten converted).
    first_units = datasets[0].units
    datasets = [datasets[0], *(to_units(ds, first_units, ds.name, whose=f" (as in "
                                        f"{datasets[0].name})") for ds in datasets[1:])]
    validation = [to_units(ds, first_units, ds.name, whose=f" (as in {datasets[0].name})")
                  for ds in validation]
    names = list(structure.inputs) + list(structure.outputs)
    for ds in list(datasets) + list(validation):
        require_signals(ds, names, argument="structure")
    if not isinstance(settings.floors, bool):
        check_floor_outputs(structure, settings.floors)
    ts = datasets[0].sample_time
    lo_t, hi_t = SAMPLE_TIME_RANGE
    if not lo_t <= ts <= hi_t:  # the model file could not be loaded
        raise DataError(f"{datasets[0].name}: sample time {ts:g} s is outside the {lo_t:g} to "
                        f"{hi_t:g} s a model file takes")
    for ds in list(datasets[1:]) + list(validation):
        if abs(ds.sample_time - ts) > 1e-9 * ts:
            theirs, ours = distinct(ds.sample_time, ts)
            raise DataError(
                f"{ds.name}: sample time {theirs} s differs from {datasets[0].name}'s {ours} s"
                f"{time_unit_hint(ds.sample_time, ts) or '; resample the records to one rate'}"
            )
    if len(settings.n_mfs) != len(structure.terms):
        raise DataError(
            f"`n_mfs`: {len(settings.n_mfs)} value(s) given for {len(structure.terms)} "
            f"regressor terms ({', '.join(structure.term_names())})"
        )
    focus = settings.resolved_focus(structure)
    if focus == "simulation" and not settings.window > structure.max_lag:
        raise DataError(
            f"`window` {settings.window} must exceed the largest lag ({structure.max_lag}): a "
            "shorter free-run window has no step of its own", argument="window")
    n_total = sum(ds.n_samples for ds in datasets)
    check_size(settings.n_mfs, len(structure.terms), len(structure.outputs), n_total)
    X, Y = stack_matrices(datasets, structure)
    _check_terms_vary(X, structure, datasets)
    first = datasets[0]
    head = min(100, first.n_samples)
    y0 = np.array([float(np.mean(first[s][:head])) for s in structure.outputs])
    units = {s: first.units.get(s, "") for s in names}
    shell = NarxModel(
        name=name,
        structure=structure,
        params=placeholder_params(structure, settings.n_mfs),
        sample_time=float(ts),
        lower=X.min(axis=0),
        upper=X.max(axis=0),
        initial_outputs=y0,
        units=units,
        output_lower=Y.min(axis=0),
        output_upper=Y.max(axis=0),
        description=description,
    )
    X_val = Y_val = None
    select = None
    sim = None
    sim_val: list[tuple[np.ndarray, np.ndarray]] = []
    ridge = settings.resolved_ridge(structure)
    chosen_on = "validation records" if validation else "training records"
    gcv_because = None  # why the simulation focus fell back to GCV
    fold = None
    if focus == "simulation":
        sim = simulation_problem(structure, datasets, shell.guard_bounds(), settings.window)
        sim_val = [(ds.matrix(structure.inputs), ds.matrix(structure.outputs))
                   for ds in validation]
        if ridge == "holdout" and not validation:
            fold, block = block_folds([d.n_samples for d in datasets], structure.max_lag,
                                      settings.window)
            if block:
                chosen_on = (f"training records, {N_FOLDS}-fold blocked cross-validation "
                             f"(blocks of {block} samples)")
            else:
                ridge, fold = "gcv", None
                need = max(1, MIN_BLOCK_LAGS * structure.max_lag)
                gcv_because = (f"the free-run window of {settings.window} samples is shorter "
                               f"than the {need} a cross-validation block needs"
                               if settings.window < need else
                               "too short for cross-validation")
    elif structure.feeds_back:
        # Prediction focus of a NARX model: keep the iterate with the lowest free-run error.
        select = free_run_score(shell, list(validation) or list(datasets))
    elif validation:
        X_val, Y_val = stack_matrices(validation, structure)
    def fit(below: bool) -> tuple[NarxModel, list[dict[str, Any]], FitResult,
                                  dict[str, Any] | None]:
        res = fit_canfis(
            X,
            Y,
            settings.n_mfs,
            max_iter=settings.resolved_max_iter(structure),
            ridge=ridge,
            X_val=X_val,
            Y_val=Y_val,
            callback=callback,
            select=select,
            focus=focus,
            simulation=sim,
            sim_max_iter=settings.sim_max_iter,
            sim_validation=sim_val,
            sim_callback=sim_callback,
            folds=fold,
            ridge_below_gcv=below,
        )
        mdl, scores = _limits_and_scores(
            dataclasses.replace(shell, params=res.params, arx=res.arx), datasets, settings)
        if not validation:
            return mdl, scores, res, None
        return _unless_it_runs_away(mdl, scores, res, shell, datasets, settings)

    model, training, result, rejected = fit(True)
    less_shrinkage = _less_shrinkage_ran_away(ridge, result, training)
    if less_shrinkage is not None:  # again with GCV's weight and the larger ones only
        model, training, result, rejected = fit(False)
        less_shrinkage["kept"] = float(result.ridge)
    # No iteration allowed in any stage: a model of more than one rule is its untrained start.
    untrained = (settings.max_iter == 0 and (focus == "prediction" or settings.sim_max_iter == 0)
                 and math.prod(settings.n_mfs) > 1)
    kept_start = result.kept_start or untrained
    model = dataclasses.replace(
        model,
        provenance={
            "package": "ebs-surrogate",
            "package_version": __version__,
            "data_sha256": _data_hash(list(datasets), names),
            "training_files": [d.name for d in datasets],
            "validation_files": [d.name for d in validation],
            "settings": settings.to_dict(),
            "fit": {
                "focus": focus,
                "ridge": float(result.ridge),
                "ridge_rule": ("fixed" if not isinstance(ridge, str) else
                               "GCV" if ridge == "gcv" else "free run on unseen data"),
                # A candidate whose free run was not finite scores None (JSON has no inf).
                "ridge_scores": [[float(a), float(b) if np.isfinite(b) else None]
                                 for a, b in result.ridge_scores],
                "chosen_on": chosen_on,
                "gcv_because": gcv_because,
                "kept_arx": bool(result.kept_arx),
                "status": int(result.status),
                "message": str(result.message),
                "n_iter": int(result.n_iter),
                "best_iter": int(result.best_iter),
                "final_cost": float(result.cost_history[-1]) if result.cost_history else None,
                "sim_n_iter": max(0, len(result.sim_cost_history) - 1),
                "sim_message": result.sim_message,
                "sim_final_cost": (float(result.sim_cost_history[-1])
                                   if result.sim_cost_history else None),
                "kept_start": bool(kept_start),
                "rejected_pick": rejected,
                # only where it happened: the files of every other fit stay as they were
                **({"less_shrinkage_ran_away": less_shrinkage} if less_shrinkage else {}),
            },
        },
    )
    val = [evaluate_model(model, d) for d in validation]
    # What training found about the model itself holds on any record (``evaluate`` repeats it).
    model_verdicts = []
    if untrained:
        flags = "--max-iter 0" + (" and --sim-max-iter 0" if focus == "simulation" else "")
        model_verdicts.append(f"training KEPT ITS UNTRAINED START (the grid partition with "
                              f"least-squares consequents): {flags} let no iteration run")
    elif kept_start:
        model_verdicts.append("training KEPT ITS UNTRAINED START (the grid partition with "
                              "least-squares consequents): no iteration improved the cost it "
                              "selects on")
    model_verdicts += sparse_term_verdicts(X, settings.n_mfs, structure.term_names())
    if result.kept_arx:
        model_verdicts.append(f"training KEPT THE ARX: on the {chosen_on} no iterate ran freer "
                              "than the linear ARX embedded in the rule grid, so every rule is "
                              "that ARX and the model adds nothing to it")
    verdicts = model_verdicts + [v for rec in training + val for v in rec["verdicts"]]
    n_params = n_parameters(settings.n_mfs, len(structure.terms), len(structure.outputs))
    if X.shape[0] <= n_params:
        verdicts.insert(len(model_verdicts), (
            f"the training records give {X.shape[0]} samples to fit {n_params} parameters: "
            "the model can reproduce them whatever the system, so their fit says nothing about "
            "it; train on longer records (and judge the model on --validation data)"))
    metrics = json_safe({"training": training, "validation": val, "verdicts": verdicts,
                         "model_verdicts": model_verdicts})
    model = dataclasses.replace(model, metrics=metrics)
    return model, result
