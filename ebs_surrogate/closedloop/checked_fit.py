"""Training with terms a model keeps only when it stays physical in closed loop.

Some regressor terms help a model on most data and, on some, open a way to a closed-loop
behaviour no plant has: the actuator preset's fed-back pressure lets the volume feel the load
(better fidelity on most seeds of the reference data) and, on one seed, gave a model that stalls
at 74 bar on a step to 180 bar.  A fit on recorded data cannot see that; the closed-loop check
(:mod:`.model_check`, no reference plant needed) can.  :func:`fit_checked` therefore trains with
such terms, runs the check, and when it has any verdict trains again without them.  The model
without them is kept unless its own check finds more runs with a finding than the first one's
(on data unlike the reference data's both can fail, and dropping the term then made models that
run away in 63 of 116 runs where the model with it had stalled in 10).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from ..data import Dataset
from ..identification.identify import TrainingSettings, train_model
from ..runtime.narx import NarxStructure, Term
from .model_check import record_closed_loop_check

__all__ = ["CheckedFit", "fit_checked", "runs_with_findings", "train_checked"]

#: ``fit(structure, n_mfs) -> (model, result)``: one training run.
FitFunction = Callable[[NarxStructure, tuple[int, ...]], tuple[Any, Any]]


@dataclass
class CheckedFit:
    """What :func:`fit_checked` kept.

    Attributes
    ----------
    model, result
        The kept model (its metrics hold the closed-loop check) and its training result.
    structure : NarxStructure
    n_mfs : tuple of int
        The kept model's structure and MFs.
    check : dict
        Its closed-loop check (:func:`~.model_check.closed_loop_check`).
    dropped : tuple of str
        Names of the checked terms training dropped (empty when the model kept them).
    because : list of str
        The check's verdicts on the model with them (empty when it passed).
    retained : tuple of str
        Names of the checked terms kept although the model with them failed the check, because
        the model without them failed it in more runs (empty otherwise).
    without : list of str
        The check's verdicts on the model without them (empty when it was not trained).
    """

    model: Any
    result: Any
    structure: NarxStructure
    n_mfs: tuple[int, ...]
    check: dict[str, Any]
    dropped: tuple[str, ...] = ()
    because: list[str] = field(default_factory=list)
    retained: tuple[str, ...] = ()
    without: list[str] = field(default_factory=list)


def runs_with_findings(check: dict[str, Any]) -> int:
    """How many runs of a closed-loop check (:func:`~.model_check.closed_loop_check`) have a
    finding: below the floor, at a guard bound, stalled, dipped or not holding a held demand
    (0 for a skipped check)."""
    runs = set(check.get("below_floor", [])) | set(check.get("at_bound", []))
    for key in ("stalled", "dipped", "sagged"):
        runs |= {text.split(":", 1)[0] for text in check.get(key, [])}
    return len(runs)


def fit_checked(fit: FitFunction, structure: NarxStructure, n_mfs: Sequence[int],
                checked: Sequence[Term] = ()) -> CheckedFit:
    """Train, check the model in closed loop, and without ``checked`` terms if it fails.

    Parameters
    ----------
    fit : callable
        ``fit(structure, n_mfs) -> (model, result)``.
    structure : NarxStructure
        The structure to try first.
    n_mfs : sequence of int
        Its MFs per term.
    checked : sequence of Term
        Terms of ``structure`` kept only when the model with them has no closed-loop verdict
        (:func:`~.model_check.closed_loop_check`: it runs away, falls below the physical floor,
        stalls, dips or does not hold a held demand).  Otherwise the model is trained again
        without them and kept, its metrics recording ``dropped_terms`` (the terms and the
        verdicts that dropped them), unless its own check finds more runs with a finding
        (:func:`runs_with_findings`); then the model with them is kept, its metrics recording
        ``retained_terms`` (the terms, the verdicts on it and those on the model without them).

    Returns
    -------
    CheckedFit
    """
    mfs = tuple(int(n) for n in n_mfs)
    model, result = fit(structure, mfs)
    check = record_closed_loop_check(model)
    names = {t.name for t in checked}
    keep = [i for i, t in enumerate(structure.terms) if t.name not in names]
    dropped = tuple(t.name for t in structure.terms if t.name in names)
    if not check.get("verdicts") or not dropped:
        return CheckedFit(model, result, structure, mfs, check)
    because = list(check["verdicts"])
    reduced = NarxStructure(structure.inputs, structure.outputs,
                            tuple(structure.terms[i] for i in keep))
    reduced_mfs = tuple(mfs[i] for i in keep)
    first = CheckedFit(model, result, structure, mfs, check)
    model, result = fit(reduced, reduced_mfs)
    model.metrics["dropped_terms"] = {"terms": list(dropped), "because": because}
    check = record_closed_loop_check(model)
    without = list(check.get("verdicts", []))
    if runs_with_findings(check) > runs_with_findings(first.check):
        first.model.metrics["retained_terms"] = {"terms": list(dropped), "because": because,
                                                 "without_them": without}
        return dataclasses.replace(first, because=because, retained=dropped, without=without)
    return CheckedFit(model, result, reduced, reduced_mfs, check, dropped, because, (), without)


def train_checked(datasets: Sequence[Dataset], structure: NarxStructure,
                  settings: TrainingSettings, checked: Sequence[Term] = (),
                  **kwargs: Any) -> CheckedFit:
    """:func:`~ebs_surrogate.identification.identify.train_model` through :func:`fit_checked`.

    ``train_checked(records, preset.structure(records), settings, preset.checked_terms,
    name=...)`` trains a preset as ``ebs-surrogate train --preset`` does; ``kwargs`` go to
    ``train_model`` (``name`` is required there).
    """
    def once(st: NarxStructure, mfs: tuple[int, ...]) -> tuple[Any, Any]:
        return train_model(datasets, st, dataclasses.replace(settings, n_mfs=mfs), **kwargs)

    return fit_checked(once, structure, settings.n_mfs, checked)
