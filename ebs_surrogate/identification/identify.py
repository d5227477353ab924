"""Identify a model from datasets and score it: the jobs behind ``train`` and ``evaluate``."""

from __future__ import annotations

import dataclasses
import hashlib
import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import __version__
from ..data import Dataset, require_signals
from ..errors import ConvergenceWarning, DataError
from ..metrics import fit_percent, max_abs_error, nrmse, rmse
from ..runtime.canfis import CanfisParams, forward
from ..runtime.narx import NarxModel, NarxStructure
from .fitchecks import check_size
from .regressors import (
    RULE_BUDGET,
    build_matrices,
    free_run,
    free_run_guarded,
    stack_matrices,
)
from .simfocus import SimulationProblem
from .training import FitResult, fit_canfis

__all__ = [
    "TrainingSettings",
    "train_model",
    "evaluate_model",
    "output_metrics",
    "json_safe",
    "format_fit",
    "select_mfs",
]


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float replaced by ``None`` (strict JSON has no NaN)."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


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
    ridge : float or "gcv"
        Shrinkage of every rule towards the ARX (:func:`ebs_surrogate.training.fit_canfis`);
        ``"gcv"`` chooses it by generalised cross-validation.
    focus : {"simulation", "prediction"}, optional
        What training minimises; default ``"simulation"`` for structures with fed-back outputs,
        ``"prediction"`` (the only one there is) for static maps.
    sim_max_iter : int
        Output-error LM iterations at most (simulation focus).
    window : int
        Samples per free-run window of the simulation focus.
    """

    n_mfs: tuple[int, ...]
    max_iter: int | None = None
    ridge: float | str = "gcv"
    focus: str | None = None
    sim_max_iter: int = 20
    window: int = 500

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

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form, stored in the model file's provenance."""
        return {"n_mfs": list(self.n_mfs), "max_iter": self.max_iter, "ridge": self.ridge,
                "focus": self.focus, "sim_max_iter": self.sim_max_iter, "window": self.window}


def _data_hash(datasets: Sequence[Dataset], names: Sequence[str]) -> str:
    digest = hashlib.sha256()
    for ds in datasets:
        digest.update(np.ascontiguousarray(ds.time).tobytes())
        for n in names:
            digest.update(n.encode())
            digest.update(np.ascontiguousarray(ds[n]).tobytes())
    return digest.hexdigest()


def output_metrics(y: np.ndarray, yhat: np.ndarray, outputs: Sequence[str]) -> dict[str, Any]:
    """Fit %, RMSE, NRMSE and max abs error per output.

    Parameters
    ----------
    y, yhat : ndarray of shape (n_samples, n_outputs)
        Measured and predicted outputs.
    outputs : sequence of str
        Output names, in column order.
    """
    fit = np.atleast_1d(fit_percent(y, yhat))
    err = np.atleast_1d(rmse(y, yhat))
    nerr = np.atleast_1d(nrmse(y, yhat))
    mx = np.atleast_1d(max_abs_error(y, yhat))
    return {
        name: {
            "fit_percent": float(fit[j]),
            "rmse": float(err[j]),
            "nrmse": float(nerr[j]),
            "max_abs_error": float(mx[j]),
        }
        for j, name in enumerate(outputs)
    }


def _fits(y: np.ndarray, yhat: np.ndarray, outputs: Sequence[str]) -> dict[str, Any]:
    with np.errstate(over="ignore", invalid="ignore"):
        return output_metrics(y, yhat, outputs)


def _score(model: NarxModel, dataset: Dataset, clamp: bool) -> dict[str, Any]:
    """Free-run and one-step metrics of one model on one record.

    ``diverged``: the free run of the model *without* the guard becomes non-finite or leaves
    the guard's output bounds (the training range widened by ``guard_margin`` spans); the
    guarded run reported beside it stays finite by construction, so this is what tells a
    model that runs away from one the guard merely trimmed.
    """
    st = model.structure
    y = dataset.matrix(st.outputs)
    with np.errstate(over="ignore", invalid="ignore"):
        yhat, flags, guarded = free_run_guarded(model, dataset, clamp=clamp)
        runaway = False
        if guarded.any():  # else the unguarded run is this very run, inside the bounds
            unguarded = dataclasses.replace(model, guard_margin=_NO_GUARD,
                                            state_margin=_NO_GUARD)
            yfree, _ = free_run(unguarded, dataset, clamp=clamp)
            _, _, ylo, yhi = model.guard_bounds()
            runaway = bool(not np.all(np.isfinite(yfree))
                           or np.any((yfree < ylo) | (yfree > yhi)))
    finite = bool(np.all(np.isfinite(yhat)))
    X, Yk = build_matrices(dataset, st)
    with np.errstate(over="ignore", invalid="ignore"):
        one = forward(model.params, X)
    return {
        "outputs": _fits(y, yhat, st.outputs),
        "one_step": _fits(Yk, one, st.outputs),
        "extrapolating_fraction": float(np.mean(flags)),
        "guarded_samples": int(np.sum(guarded)),
        "diverged": bool(not finite or runaway),
    }


#: Guard margin that disables the guard (the unguarded run behind ``diverged``).
_NO_GUARD = 1e300


def evaluate_model(model: NarxModel, dataset: Dataset, *, clamp: bool = False) -> dict[str, Any]:
    """Free-run ``model`` over ``dataset`` and score every output against the measurement.

    Returns
    -------
    dict
        ``{"data", "n_samples", "extrapolating_fraction", "guarded_samples", "diverged",
        "outputs": {name: free-run metrics}, "one_step": {name: one-step metrics},
        "arx": {the same for the model's ARX baseline} or None, "verdicts": [plain lines]}``.
        ``diverged`` means the model's free run without the guard becomes non-finite or runs
        out of the guard's output bounds (the guarded run in ``outputs`` stays finite);
        ``verdicts`` lists every reason not to trust the fit (diverged, guard acted, worse than
        the ARX, negative fit).
    """
    st = model.structure
    require_signals(dataset, st.outputs, option="outputs")
    rep: dict[str, Any] = {"data": dataset.name, "n_samples": dataset.n_samples}
    rep.update(_score(model, dataset, clamp))
    rep["arx"] = None if model.arx is None else _score(model.arx_model(), dataset, clamp)
    rep["verdicts"] = _verdicts(rep)
    return rep


def _verdicts(rep: dict[str, Any]) -> list[str]:
    """Plain-language reasons not to trust a fit (empty when there are none)."""
    lines = []
    where = rep["data"] or "the data"
    if rep["diverged"]:
        lines.append(
            f"the CANFIS free run on {where} DIVERGES: without the guard it runs away from the "
            f"training range (the guarded run was bounded on {rep['guarded_samples']} samples); "
            "do not use this model"
        )
    elif rep["guarded_samples"]:
        lines.append(
            f"the CANFIS free run on {where} left the training range: the guard bounded it on "
            f"{rep['guarded_samples']} of {rep['n_samples']} samples (the model is "
            "extrapolating there)"
        )
    neg = [k for k, v in rep["outputs"].items() if not v["fit_percent"] >= 0]
    if neg:
        lines.append(f"the CANFIS free run on {where} has a negative fit for {', '.join(neg)}: "
                     "it is worse than predicting the mean")
    arx = rep.get("arx")
    if arx is not None:
        worse = [
            f"{k} {format_fit(v['fit_percent']).strip()} vs ARX "
            f"{format_fit(arx['outputs'][k]['fit_percent']).strip()}"
            for k, v in rep["outputs"].items()
            if not v["fit_percent"] >= arx["outputs"][k]["fit_percent"]
        ]
        if worse:
            lines.append(f"the CANFIS free run on {where} is WORSE than the linear ARX of the "
                         f"same regressors ({'; '.join(worse)})")
    return lines


def format_fit(value: float | None) -> str:
    """A fit in percent in a fixed width of 9: ``' 97.36 %'``, ``'< -1e3 %'``, ``'diverged'``."""
    if value is None or not math.isfinite(value):
        return " diverged"
    if value < -1000:
        return " < -1e3 %"
    return f"{value:7.2f} %"


def _placeholder_params(structure: NarxStructure, n_mfs: Sequence[int]) -> CanfisParams:
    """Zero parameters of the right shapes (the model shell the free-run selector fills in)."""
    d, m = len(structure.terms), len(structure.outputs)
    rules = int(np.prod(n_mfs))
    return CanfisParams(
        tuple(int(n) for n in n_mfs),
        tuple(np.linspace(0.0, 1.0, int(n)) for n in n_mfs),
        tuple(np.zeros(int(n)) for n in n_mfs),
        np.zeros((rules, d + 1, m)),
    )


def _free_run_score(
    shell: NarxModel, records: Sequence[Dataset]
) -> Callable[[CanfisParams], float]:
    """Score of an iterate: mean over records and outputs of ``1 - fit/100`` in free run."""
    outputs = shell.structure.outputs
    targets = [(ds, ds.matrix(outputs)) for ds in records]

    def score(params: CanfisParams) -> float:
        model = dataclasses.replace(shell, params=params)
        losses: list[float] = []
        with np.errstate(all="ignore"):
            for ds, y in targets:
                yhat, _ = free_run(model, ds)
                losses.extend(1.0 - np.atleast_1d(fit_percent(y, yhat)) / 100.0)
        value = float(np.mean(losses))
        return value if np.isfinite(value) else math.inf

    return score


def select_mfs(
    datasets: Sequence[Dataset],
    structure: NarxStructure,
    *,
    validation: Sequence[Dataset] = (),
    budget: int = RULE_BUDGET,
    max_mfs: int = 4,
    max_iter: int = 8,
    callback: Callable[[tuple[int, ...], float], None] | None = None,
) -> tuple[int, ...]:
    """Choose the MFs per term greedily on free-run error, within a rule budget (``--mfs auto``).

    Start from one MF on every term (the ARX).  Each round tries one more MF on each term in
    turn (up to ``max_mfs``, keeping at most ``budget`` rules), fits every candidate for the
    one-step error (``max_iter`` LM iterations, GCV shrinkage: a cheap proxy of the final fit)
    and scores its guarded free run on ``validation`` (else the training records) as the mean
    of ``1 - fit/100`` over records and outputs.  The best candidate is kept while it lowers
    the score by more than 0.1 point of fit; otherwise the search stops.

    Returns
    -------
    tuple of int
        MFs per term, in term order.
    """
    d = len(structure.terms)
    check_size((1,) * d, d, len(structure.outputs), sum(ds.n_samples for ds in datasets))
    X, Y = stack_matrices(datasets, structure)
    shell = NarxModel(
        name="candidate", structure=structure, params=_placeholder_params(structure, (1,) * d),
        sample_time=float(datasets[0].sample_time), lower=X.min(axis=0), upper=X.max(axis=0),
        initial_outputs=Y[0], output_lower=Y.min(axis=0), output_upper=Y.max(axis=0),
    )
    score = _free_run_score(shell, list(validation) or list(datasets))

    def fit_score(n_mfs: tuple[int, ...]) -> float:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            res = fit_canfis(X, Y, n_mfs, max_iter=max_iter, focus="prediction")
        return score(res.params)

    best = (1,) * d
    best_score = fit_score(best)
    if callback is not None:
        callback(best, best_score)
    while True:
        round_best: tuple[tuple[int, ...], float] | None = None
        for i in range(d):
            cand = tuple(n + 1 if k == i else n for k, n in enumerate(best))
            if cand[i] > max_mfs or math.prod(cand) > budget:
                continue
            sc = fit_score(cand)
            if callback is not None:
                callback(cand, sc)
            if round_best is None or sc < round_best[1]:
                round_best = (cand, sc)
        if round_best is None or not round_best[1] < best_score - 1e-3:
            return best
        best, best_score = round_best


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
    Levenberg-Marquardt (:func:`ebs_surrogate.training.fit_canfis`).  With fed-back outputs
    the default focus is the free run (simulation focus, started from the one-step solution);
    ``validation`` records then pick the iterate with the lowest windowed free-run error.  A
    static map is fitted for the one-step error (the paper's method), with ``validation``
    picking the iterate of the best one-step validation error.  Free-run and one-step
    metrics, beside those of the linear ARX of the same regressors, on every training and
    validation record go into the model's ``metrics``, with plain-language ``verdicts``.

    Raises
    ------
    DataError
        If the records lack a signal, differ in sample time, ``n_mfs`` does not match, or the
        model would be too large to train.
    """
    if not datasets:
        raise DataError("`datasets`: at least one training record is needed")
    names = list(structure.inputs) + list(structure.outputs)
    for ds in list(datasets) + list(validation):
        require_signals(ds, names, option="signals")
    ts = datasets[0].sample_time
    for ds in list(datasets[1:]) + list(validation):
        if abs(ds.sample_time - ts) > 1e-9 * ts:
            raise DataError(
                f"{ds.name}: sample time {ds.sample_time:g} s differs from "
                f"{datasets[0].name}'s {ts:g} s; resample the records to one rate"
            )
    if len(settings.n_mfs) != len(structure.terms):
        raise DataError(
            f"`n_mfs`: {len(settings.n_mfs)} value(s) given for {len(structure.terms)} "
            f"regressor terms ({', '.join(structure.term_names())})"
        )
    focus = settings.resolved_focus(structure)
    n_total = sum(ds.n_samples for ds in datasets)
    check_size(settings.n_mfs, len(structure.terms), len(structure.outputs), n_total)
    X, Y = stack_matrices(datasets, structure)
    first = datasets[0]
    head = min(100, first.n_samples)
    y0 = np.array([float(np.mean(first[s][:head])) for s in structure.outputs])
    units = {s: first.units.get(s, "") for s in names}
    shell = NarxModel(
        name=name,
        structure=structure,
        params=_placeholder_params(structure, settings.n_mfs),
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
    if focus == "simulation":
        sim = simulation_problem(structure, datasets, shell.guard_bounds(), settings.window)
        sim_val = [(ds.matrix(structure.inputs), ds.matrix(structure.outputs))
                   for ds in validation]
    elif structure.feeds_back:
        # Prediction focus of a NARX model: keep the iterate with the lowest free-run error.
        select = _free_run_score(shell, list(validation) or list(datasets))
    elif validation:
        X_val, Y_val = stack_matrices(validation, structure)
    result = fit_canfis(
        X,
        Y,
        settings.n_mfs,
        max_iter=settings.resolved_max_iter(structure),
        ridge=settings.ridge,
        X_val=X_val,
        Y_val=Y_val,
        callback=callback,
        select=select,
        focus=focus,
        simulation=sim,
        sim_max_iter=settings.sim_max_iter,
        sim_validation=sim_val,
        sim_callback=sim_callback,
    )
    kept_start = result.kept_start
    model = dataclasses.replace(
        shell,
        params=result.params,
        arx=result.arx,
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
            },
        },
    )
    training = [evaluate_model(model, d) for d in datasets]
    val = [evaluate_model(model, d) for d in validation]
    verdicts = [v for rec in training + val for v in rec["verdicts"]]
    if kept_start:
        verdicts.insert(0, "training KEPT ITS UNTRAINED START (the grid partition with "
                           "least-squares consequents): no iteration improved the cost it "
                           "selects on")
    metrics = json_safe({"training": training, "validation": val, "verdicts": verdicts})
    model = dataclasses.replace(model, metrics=metrics)
    return model, result
