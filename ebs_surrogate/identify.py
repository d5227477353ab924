"""Identify a model from datasets and score it: the jobs behind ``train`` and ``evaluate``."""

from __future__ import annotations

import dataclasses
import hashlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from . import __version__
from .canfis import CanfisParams
from .data import Dataset, require_signals
from .errors import DataError
from .metrics import fit_percent, max_abs_error, nrmse, rmse
from .narx import NarxModel, NarxStructure
from .regressors import free_run, stack_matrices
from .training import FitResult, fit_canfis

__all__ = ["TrainingSettings", "train_model", "evaluate_model", "output_metrics", "json_safe"]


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
    max_iter : int
        Levenberg-Marquardt iterations at most.
    ridge : float
        Ridge penalty of the consequent least squares (0: plain least squares).
    """

    n_mfs: tuple[int, ...]
    max_iter: int = 60
    ridge: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form, stored in the model file's provenance."""
        return {"n_mfs": list(self.n_mfs), "max_iter": self.max_iter, "ridge": self.ridge}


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


def evaluate_model(model: NarxModel, dataset: Dataset, *, clamp: bool = False) -> dict[str, Any]:
    """Free-run ``model`` over ``dataset`` and score every output against the measurement.

    Returns
    -------
    dict
        ``{"data": name, "n_samples": N, "extrapolating_fraction": f, "outputs": {...}}``.
    """
    st = model.structure
    require_signals(dataset, st.outputs, option="outputs")
    with np.errstate(over="ignore", invalid="ignore"):
        yhat, flags = free_run(model, dataset, clamp=clamp)
        y = dataset.matrix(st.outputs)
        metrics = output_metrics(y, yhat, st.outputs)
    return {
        "data": dataset.name,
        "n_samples": dataset.n_samples,
        "extrapolating_fraction": float(np.mean(flags)),
        "diverged": bool(not np.all(np.isfinite(yhat))),
        "outputs": metrics,
    }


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


def train_model(
    datasets: Sequence[Dataset],
    structure: NarxStructure,
    settings: TrainingSettings,
    *,
    name: str,
    validation: Sequence[Dataset] = (),
    callback: Callable[[int, float, float | None], None] | None = None,
    description: str = "",
) -> tuple[NarxModel, FitResult]:
    """Identify a CANFIS model of ``structure`` from ``datasets``.

    Consequents by least squares, antecedents by Levenberg-Marquardt (see
    :func:`ebs_surrogate.training.fit_canfis`); with ``validation`` data the parameters of the
    best one-step validation error are kept.  Free-run metrics on every training and validation
    record go into the model's ``metrics``.

    Raises
    ------
    DataError
        If the records lack a signal, differ in sample time, or ``n_mfs`` does not match.
    """
    if not datasets:
        raise DataError("--data: at least one training file is needed")
    names = list(structure.inputs) + list(structure.outputs)
    for ds in list(datasets) + list(validation):
        require_signals(ds, names, option="--inputs/--outputs")
    ts = datasets[0].sample_time
    for ds in list(datasets[1:]) + list(validation):
        if abs(ds.sample_time - ts) > 1e-9 * ts:
            raise DataError(
                f"{ds.name}: sample time {ds.sample_time:g} s differs from "
                f"{datasets[0].name}'s {ts:g} s; resample with --resample"
            )
    if len(settings.n_mfs) != len(structure.terms):
        raise DataError(
            f"--mfs: {len(settings.n_mfs)} value(s) given for {len(structure.terms)} regressor "
            f"terms ({', '.join(structure.term_names())})"
        )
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
    )
    X_val = Y_val = None
    select = None
    if structure.feeds_back:
        # A NARX model is used in free run, which the one-step cost does not measure: keep the
        # iterate with the lowest free-run error (on the validation records if given).
        select = _free_run_score(shell, list(validation) or list(datasets))
    elif validation:
        X_val, Y_val = stack_matrices(validation, structure)
    result = fit_canfis(
        X,
        Y,
        settings.n_mfs,
        max_iter=settings.max_iter,
        ridge=settings.ridge,
        X_val=X_val,
        Y_val=Y_val,
        callback=callback,
        select=select,
    )
    model = dataclasses.replace(
        shell,
        params=result.params,
        provenance={
            "package": "ebs-surrogate",
            "package_version": __version__,
            "data_sha256": _data_hash(list(datasets), names),
            "training_files": [d.name for d in datasets],
            "validation_files": [d.name for d in validation],
            "settings": settings.to_dict(),
            "fit": {
                "status": int(result.status),
                "message": str(result.message),
                "n_iter": int(result.n_iter),
                "best_iter": int(result.best_iter),
                "final_cost": float(result.cost_history[-1]) if result.cost_history else None,
            },
        },
        description=description,
    )
    metrics = json_safe({
        "training": [evaluate_model(model, d) for d in datasets],
        "validation": [evaluate_model(model, d) for d in validation],
    })
    model = dataclasses.replace(model, metrics=metrics)
    return model, result
