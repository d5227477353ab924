"""Reproduce the paper's identification study: n = 2 ... 5 MFs, three validation sets."""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..data import Dataset
from ..errors import ConvergenceWarning
from ..identification.evaluation import arx_baseline_fit, evaluate_model
from ..identification.freerun import free_run
from ..identification.identify import TrainingSettings, train_model
from ..identification.regressors import PRESETS
from ..runtime.narx import NarxModel

__all__ = ["PaperStudy", "run_paper_study", "fit_table_markdown"]


@dataclass
class PaperStudy:
    """Models and scores of the paper reproduction.

    Attributes
    ----------
    models : dict of int to NarxModel
        The paper-structure model for each number of MFs per input.
    fits : dict of int to dict of str to dict of str to float
        ``fits[n][data_name][output]`` = free-run fit % on that record.
    predictions : dict of int to dict of str to ndarray
        ``predictions[n][data_name]`` = free-run outputs, shape (n_samples, n_outputs).
    train : Dataset
    validation : dict of str to Dataset
    figures : dict of str to Path
        Figure files written (empty until
        :func:`ebs_surrogate.reporting.paper_plots.write_paper_figures` ran).
    arx_fits : dict of str to dict of str to float
        ``arx_fits[data_name][output]``: free-run fit % of the linear ARX of the same
        regressors (the same for every ``n``), the better of its guarded and plain free run:
        the fit the verdicts compare with.
    verdicts : dict of int to list of str
        Per ``n``: every reason not to trust the model on the validation records (worse than
        the ARX, diverged, ...), as ``evaluate`` prints them.
    fit_messages : dict of int to str
        Per ``n``: how the Levenberg-Marquardt fit stopped, with "" when it converged.
    """

    models: dict[int, NarxModel]
    fits: dict[int, dict[str, dict[str, float]]]
    predictions: dict[int, dict[str, np.ndarray]]
    train: Dataset
    validation: dict[str, Dataset]
    train_seconds: dict[int, float] = field(default_factory=dict)
    figures: dict[str, Path] = field(default_factory=dict)
    arx_fits: dict[str, dict[str, float | None]] = field(default_factory=dict)
    verdicts: dict[int, list[str]] = field(default_factory=dict)
    fit_messages: dict[int, str] = field(default_factory=dict)

    @property
    def outputs(self) -> tuple[str, ...]:
        """Output names of the paper structure."""
        return PRESETS["paper"].outputs

    def summary(self) -> dict[str, Any]:
        """JSON-able numbers: fit % per n, data set and output; training times."""
        return {
            "fit_percent": {str(n): f for n, f in self.fits.items()},
            "train_seconds": {str(n): t for n, t in self.train_seconds.items()},
            "n4_not_worse_than_n2_pressure": {
                name: self.fits[4][name]["actuator_pressure"]
                >= self.fits[2][name]["actuator_pressure"]
                for name in self.validation
            }
            if 2 in self.fits and 4 in self.fits
            else {},
            "arx_fit_percent": self.arx_fits,
            "verdicts": {str(n): v for n, v in self.verdicts.items()},
            "not_converged": {str(n): m for n, m in self.fit_messages.items() if m},
        }


def run_paper_study(
    train: Dataset,
    validation: Mapping[str, Dataset],
    *,
    n_values: Sequence[int] = (2, 3, 4, 5),
    max_iter: int = 60,
    progress: Callable[[str], None] | None = None,
) -> PaperStudy:
    """Train the paper's structure for every ``n`` and score it on each record (free run).

    Parameters
    ----------
    train : Dataset
        Training record (pedal_travel, mc_pressure, actuator_volume, actuator_pressure).
    validation : mapping of str to Dataset
        The validation records by name (the paper has three).
    n_values : sequence of int
        Membership functions per input to compare (the paper compares 2 and 4).
    max_iter : int
        Levenberg-Marquardt iterations at most.
    progress : callable, optional
        Called with a short text before each training.
    """
    import time

    preset = PRESETS["paper"]
    structure = preset.structure()
    models: dict[int, NarxModel] = {}
    fits: dict[int, dict[str, dict[str, float]]] = {}
    preds: dict[int, dict[str, np.ndarray]] = {}
    seconds: dict[int, float] = {}
    arx: dict[str, dict[str, float | None]] = {}
    verdicts: dict[int, list[str]] = {}
    messages: dict[int, str] = {}
    records = {"train": train, **dict(validation)}
    for n in n_values:
        if progress is not None:
            progress(f"paper model, n = {n}")
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            # a fit that used its whole budget is part of the study's result (fit_messages),
            # which the report states per n; the library's warning would repeat it
            warnings.simplefilter("ignore", ConvergenceWarning)
            model, _ = train_model(
                [train],
                structure,
                TrainingSettings(n_mfs=(n, n), max_iter=max_iter),
                name=f"paper_n{n}",
                description=f"{preset.description} (n = {n})",
            )
        seconds[n] = time.perf_counter() - t0
        models[n] = model
        fits[n] = {}
        preds[n] = {}
        verdicts[n] = list(model.metrics.get("model_verdicts", []))
        fit = model.provenance["fit"]
        messages[n] = "" if int(fit["status"]) > 0 else str(fit["message"])
        for name, ds in records.items():
            rep = evaluate_model(model, ds)
            fits[n][name] = {k: v["fit_percent"] for k, v in rep["outputs"].items()}
            if rep["arx"] is not None:
                # the fit the verdicts compare with: the better of its guarded and plain run
                arx[name] = {k: arx_baseline_fit(rep["arx"], k) for k in rep["arx"]["outputs"]}
            if name != "train":
                verdicts[n] += rep["verdicts"]
            preds[n][name] = free_run(model, ds)[0]
    return PaperStudy(models, fits, preds, train, dict(validation), seconds, arx_fits=arx,
                      verdicts=verdicts, fit_messages=messages)


def fit_table_markdown(fits: Mapping[Any, Mapping[str, Mapping[str, float]]],
                       records: Sequence[str], outputs: Sequence[str], *,
                       row_label: str = "n") -> str:
    """A markdown table of fit % with one row per model and a column per record and output."""
    head = [row_label] + [f"{r} {o}" for r in records for o in outputs]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for key, per in fits.items():
        cells = [str(key)] + [f"{per[r][o]:.2f}" for r in records for o in outputs]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
