"""Score a model on a record: free-run and one-step metrics, verdicts, the ``evaluate`` job.

:func:`evaluate_model` is what ``ebs-surrogate evaluate`` runs and what
:func:`~.identify.train_model` stores in a model file's ``metrics``; :func:`free_run_score` is
the free-run loss the training and the ``--mfs auto`` search select iterates and candidates on.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ..data import Dataset, require_signals
from ..metrics import fit_percent, max_abs_error, nrmse, rmse
from ..runtime.canfis import CanfisParams, forward
from ..runtime.narx import NarxModel
from .freerun import continue_free_run, free_run, free_run_guarded, given_rows
from .regressors import build_matrices

__all__ = [
    "evaluate_model",
    "START_CHOICES",
    "arx_baseline_fit",
    "strict_verdicts",
    "range_excursions",
    "output_metrics",
    "free_run_score",
    "json_safe",
    "format_fit",
    "fit_text",
    "flat_output",
    "model_verdicts",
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


Run = tuple[np.ndarray, np.ndarray, np.ndarray]


def _score(model: NarxModel, dataset: Dataset, clamp: bool, run: Run | None = None,
           *, plain: bool = False, start: str = "record") -> dict[str, Any]:
    """Free-run and one-step metrics of one model on one record.

    ``diverged``: the free run of the model *without* the guard becomes non-finite or leaves
    the guard's output bounds (the training range widened by ``guard_margin`` spans); the
    guarded run reported beside it stays finite by construction, so this is what tells a
    model that runs away from one the guard merely trimmed.  ``plain`` adds
    ``unguarded_outputs``, the fits of that unguarded run (None where the guard did not act:
    the run is the guarded one).
    """
    st = model.structure
    y = dataset.matrix(st.outputs)
    y0, head = (y[0], 1) if start == "initial" else (None, given_rows(model, dataset))
    with np.errstate(over="ignore", invalid="ignore"):
        yhat, flags, guarded = (free_run_guarded(model, dataset, clamp=clamp, y0=y0)
                                if run is None else run)
        runaway = False
        yfree = None
        if guarded.any():  # else the unguarded run is this very run, inside the bounds
            unguarded = dataclasses.replace(model, guard_margin=_NO_GUARD,
                                            state_margin=_NO_GUARD)
            # Both runs are the same up to the first guarded sample.
            k0 = int(np.argmax(guarded))
            yfree = continue_free_run(unguarded, dataset.matrix(st.inputs), yhat[:k0],
                                      clamp=clamp)
            _, _, ylo, yhi = model.guard_bounds()
            runaway = bool(not np.all(np.isfinite(yfree))
                           or np.any((yfree < ylo) | (yfree > yhi)))
    finite = bool(np.all(np.isfinite(yhat)))
    X, Yk = build_matrices(dataset, st)
    with np.errstate(over="ignore", invalid="ignore"):
        one = forward(model.params, X)
    # The free run is scored on the samples it computes: the first `head` rows are given (the
    # record's state, or the initial outputs), exact by construction.
    score = {
        "outputs": _fits(y[head:], yhat[head:], st.outputs),
        "one_step": _fits(Yk, one, st.outputs),
        "extrapolating_fraction": float(np.mean(flags[head:])),
        "guarded_samples": int(np.sum(guarded)),
        "limited_samples": int(np.sum(model.limited_samples(yhat[head:]))),
        "diverged": bool(not finite or runaway),
    }
    if plain:
        score["unguarded_outputs"] = (None if yfree is None
                                      else _fits(y[head:], yfree[head:], st.outputs))
    return score


#: Where :func:`evaluate_model`'s free runs start (``evaluate --start``, ``predict --start``).
START_CHOICES = ("record", "initial")

#: Guard margin that disables the guard (the unguarded run behind ``diverged``).
_NO_GUARD = 1e300


def evaluate_model(model: NarxModel, dataset: Dataset, *, clamp: bool = False,
                   run: Run | None = None, start: str = "record") -> dict[str, Any]:
    """Free-run ``model`` over ``dataset`` and score every output against the measurement.

    ``run`` is the model's guarded free run over the record, ``(Y, extrapolating, guarded)`` of
    :func:`~.freerun.free_run_guarded` with the same ``clamp``, when the caller has it
    already (training does); it is used as given.  ``start`` is where the free runs (the
    model's and its ARX's) start: ``"record"`` from the record's first ``max_lag`` samples
    (:func:`~.freerun.free_run`), ``"initial"`` from its first output samples held before
    the start, as an FMU starts from its ``<output>_initial`` parameters.  The free-run
    metrics score the samples the run computes, not the given first rows (the record's first
    ``max_lag`` samples, or the first sample), which match the measurement by construction.

    Returns
    -------
    dict
        ``{"data", "n_samples", "start", "extrapolating_fraction", "guarded_samples",
        "limited_samples", "diverged",
        "outputs": {name: free-run metrics}, "one_step": {name: one-step metrics},
        "arx": {the same for the model's ARX baseline, with "unguarded_outputs"} or None,
        "excursions": [...],
        "verdicts": [plain lines]}``; ``excursions`` is :func:`range_excursions` of the
        record.
        ``limited_samples`` counts the samples an output limit held (the model's saturation,
        see :mod:`.limits`; not a guard action).  ``diverged`` means the model's free run
        without the guard becomes non-finite or runs out of the guard's output bounds (the
        guarded run in ``outputs`` stays finite; for a static map the verdict says that it
        extrapolates); ``verdicts`` lists every reason not to trust the fit (diverged, guard
        acted, worse than the ARX -- the better of the ARX's guarded and plain free run --,
        negative fit).
    """
    st = model.structure
    require_signals(dataset, st.outputs, argument="model", what="model outputs")
    if start not in START_CHOICES:
        raise ValueError(f"`start` is {start!r}; expected one of {', '.join(START_CHOICES)}")
    rep: dict[str, Any] = {"data": dataset.name, "n_samples": dataset.n_samples,
                           "start": start}
    rep.update(_score(model, dataset, clamp, run, start=start))
    rep["arx"] = (None if model.arx is None
                  else _score(model.arx_model(), dataset, clamp, plain=True, start=start))
    rep["excursions"] = range_excursions(model, dataset)
    rep["verdicts"] = _verdicts(rep, static=not st.feeds_back)
    return rep


def model_verdicts(metrics: dict[str, Any]) -> list[str]:
    """The verdicts of a model's ``metrics`` about the model itself, not about one record.

    Training kept its untrained start or the ARX, and the closed-loop check of a plant model:
    these hold on any record, so ``evaluate`` repeats them.  Model files written before
    ``metrics["model_verdicts"]`` existed have them only among ``metrics["verdicts"]``; they
    are picked out of those.
    """
    if "model_verdicts" in metrics:
        return [str(v) for v in metrics["model_verdicts"]]
    check = metrics.get("closed_loop_check") or {}
    return [str(v) for v in metrics.get("verdicts", []) if str(v).startswith("training KEPT")
            ] + [str(v) for v in check.get("verdicts", [])]


def range_excursions(model: NarxModel, dataset: Dataset) -> list[dict[str, Any]]:
    """Regressor terms whose values in a record leave the model's training range.

    The terms are built from the record's measured signals (as in the one-step prediction), so
    this says what the *data* ask of the model, whatever its free run does: a record that goes
    beyond the training data makes every model extrapolate there, and the cure is training data
    that cover it.

    Parameters
    ----------
    model : NarxModel
        Model with training ranges ``lower`` and ``upper`` per term.
    dataset : Dataset
        Record with the model's inputs and outputs.

    Returns
    -------
    list of dict
        One entry per term with a value outside ``[lower, upper]``, the largest excursion
        first: ``term`` (its name), ``min`` and ``max`` in the record, ``lower`` and ``upper``
        (the training range), ``below`` and ``above`` (fractions of the record's regressor rows
        under and over it) and ``beyond`` (the largest distance outside, in spans of the
        training range).
    """
    X, _ = build_matrices(dataset, model.structure)
    if X.shape[0] == 0:
        return []
    lo, hi = np.asarray(model.lower, dtype=float), np.asarray(model.upper, dtype=float)
    found = []
    for i, term in enumerate(model.structure.terms):
        x = X[:, i]
        below, above = int(np.count_nonzero(x < lo[i])), int(np.count_nonzero(x > hi[i]))
        if below or above:
            xmin, xmax = float(np.min(x)), float(np.max(x))
            span = max(float(hi[i] - lo[i]), 1e-300)
            found.append({"term": term.name, "min": xmin, "max": xmax, "lower": float(lo[i]),
                          "upper": float(hi[i]), "below": below / X.shape[0],
                          "above": above / X.shape[0],
                          "beyond": max(lo[i] - xmin, xmax - hi[i], 0.0) / span})
    found.sort(key=lambda e: -e["beyond"])
    return found


#: A free-run fit below this (the error's norm more than half the output's variation about its
#: mean) is reported in plain words, whatever the ARX does: a positive fit is not a good one.
POOR_FIT_PERCENT = 50.0

#: The CANFIS free run is called worse than the ARX when its fit is lower by at least this
#: (points of fit %): the resolution fits are printed with.
WORSE_MARGIN_POINTS = 0.01

#: The words of the verdict that the guard bounded a free run that does not diverge: a fact
#: about the run (the samples are counted), not a fault of the model (``train --strict``).
GUARD_ACTED = "left the training range: the guard bounded it"
#: The words of the verdict of a free-run fit below :data:`POOR_FIT_PERCENT`: reported, and
#: not failed by ``--strict`` (which fails the model's faults the issue names).
POOR_FIT = "misses more than half of the variation"


def strict_verdicts(verdicts: Sequence[str]) -> list[str]:
    """The verdicts that fail ``train --strict``: all but the guard's bounded samples of a run
    that does not diverge and a poor free-run fit (kept: the model diverges, is worse than the
    ARX, has a negative fit, kept its start or the ARX, fails the closed-loop check, or has
    more parameters than samples)."""
    return [v for v in verdicts if GUARD_ACTED not in v and POOR_FIT not in v]


def _verdicts(rep: dict[str, Any], *, static: bool = False) -> list[str]:
    """Plain-language reasons not to trust a fit (empty when there are none); ``static``: no
    output is fed back (a static map, whose "diverged" is an extrapolation, worded so)."""
    lines = []
    where = rep["data"] or "the data"
    if rep["diverged"] and static:  # no feedback: nothing runs away, it extrapolates
        lines.append(
            f"the CANFIS map on {where} EXTRAPOLATES WILDLY: where its inputs leave the "
            "training range, its outputs without the guard leave theirs by more than half "
            f"their span (the guard bounded {rep['guarded_samples']} samples); do not use "
            "this model"
        )
    elif rep["diverged"]:
        lines.append(
            f"the CANFIS free run on {where} DIVERGES: without the guard it runs away from the "
            f"training range (the guarded run was bounded on {rep['guarded_samples']} samples); "
            "do not use this model"
        )
    elif rep["guarded_samples"]:
        lines.append(
            f"the CANFIS free run on {where} {GUARD_ACTED} on "
            f"{rep['guarded_samples']} of {rep['n_samples']} samples (the model is "
            "extrapolating there)"
        )
    flat = [k for k, v in rep["outputs"].items() if flat_output(v)]
    if flat:
        errors = ", ".join(f"{k} {rep['outputs'][k]['rmse']:.4g}" for k in flat)
        lines.append(f"{', '.join(flat)} never changes on {where}: the fit % (the error against "
                     f"the output's variation) is undefined there (RMSE: {errors})")
    neg = [k for k, v in rep["outputs"].items() if not v["fit_percent"] >= 0 and k not in flat]
    if neg:
        lines.append(f"the CANFIS free run on {where} has a negative fit for {', '.join(neg)}: "
                     "it is worse than predicting the mean")
    poor = [k for k, v in rep["outputs"].items()
            if 0 <= v["fit_percent"] < POOR_FIT_PERCENT and k not in flat]
    if poor:
        one_step = rep.get("one_step") or {}
        fits = "; ".join(
            f"{k} {format_fit(rep['outputs'][k]['fit_percent']).strip()}"
            + (f", one-step {fit_text(one_step[k]).strip()}"
               if k in one_step else "") for k in poor)
        lines.append(f"the CANFIS free run on {where} misses more than half of the variation "
                     f"of {', '.join(poor)} ({fits}): the model does not reproduce it in "
                     "simulation")
    arx = rep.get("arx")
    if arx is not None:
        # worse by at least the 0.01 points a fit prints with: a model that kept the ARX
        # matches it to rounding, and "WORSE" beside two equal numbers says nothing
        worse = [
            f"{k} {format_fit(v['fit_percent']).strip()} vs ARX {_arx_fit_text(arx, k)}"
            for k, v in rep["outputs"].items()
            if k not in flat and _below(v["fit_percent"], arx_baseline_fit(arx, k))
        ]
        if worse:
            lines.append(f"the CANFIS free run on {where} is WORSE than the linear ARX of the "
                         f"same regressors ({'; '.join(worse)})")
    return lines


def _below(fit: float | None, arx_fit: float | None) -> bool:
    """Whether ``fit`` is below the ARX's by the printed resolution (or is undefined)."""
    return arx_fit is not None and not (fit is not None
                                        and fit > arx_fit - WORSE_MARGIN_POINTS)


def arx_baseline_fit(arx: dict[str, Any], output: str) -> float | None:
    """The ARX baseline's free-run fit: the better of its guarded and its plain run.

    The ARX's guard can cost it more than it saves where the data leave the training range (a
    linear model extrapolates gracefully); the comparison is with the stronger baseline.
    ``None`` where the stored fit is (metrics read back from JSON hold a non-finite fit, such
    as that of an output that never changes, as ``null``) and the plain run is not better.
    """
    fit = arx["outputs"][output]["fit_percent"]
    plain = (arx.get("unguarded_outputs") or {}).get(output, {}).get("fit_percent")
    if plain is not None and math.isfinite(plain) and (fit is None or not plain <= fit):
        return float(plain)
    return None if fit is None else float(fit)


def _arx_fit_text(arx: dict[str, Any], output: str) -> str:
    best = arx_baseline_fit(arx, output)
    text = format_fit(best).strip()
    if best != arx["outputs"][output]["fit_percent"]:
        text += " (its run without the guard)"
    return text


def flat_output(m: dict[str, Any] | None) -> bool:
    """Whether the fit in output metrics ``m`` (of :func:`output_metrics`) is undefined because the
    measured output never changes over the scored samples (a record at rest, a one-sample
    one-step score): its range is 0, so the NRMSE is infinite (None in JSON) with a finite RMSE."""
    if not m:
        return False
    err, nerr = m.get("rmse"), m.get("nrmse")
    return err is not None and math.isfinite(err) and (nerr is None or not math.isfinite(nerr))


def fit_text(m: dict[str, Any] | None) -> str:
    """:func:`format_fit` of output metrics ``m``: ``' constant'`` where the fit is undefined
    (:func:`flat_output`), ``'      n/a'`` without metrics."""
    if m is None:
        return "      n/a"
    return " constant" if flat_output(m) else format_fit(m.get("fit_percent"))


def format_fit(value: float | None) -> str:
    """A fit in percent in a fixed width of 9: ``' 97.36 %'``, ``'< -1e3 %'``, ``'diverged'``."""
    if value is None or not math.isfinite(value):
        return " diverged"
    if value < -1000:
        return " < -1e3 %"
    return f"{value:7.2f} %"


def free_run_score(
    shell: NarxModel, records: Sequence[Dataset]
) -> Callable[[CanfisParams], float]:
    """The free-run loss of a parameter set: mean over records and outputs of ``1 - fit/100``.

    Parameters
    ----------
    shell : NarxModel
        The model whose ``params`` each call replaces (structure, bounds, guard).
    records : sequence of Dataset
        Records to free-run over.

    Returns
    -------
    callable
        ``score(params) -> float``; ``inf`` when the free run is not finite.
    """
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
