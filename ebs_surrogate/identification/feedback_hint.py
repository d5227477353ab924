"""Does a static map leave out dynamics the outputs have?  A check for ``train``'s report.

A structure without fed-back outputs (``train``'s default, and the paper's) is a static map of
lagged inputs.  On a process with dynamics of its own it fits poorly whatever its partition, and
the cure is a structural one (``--output-lags``), which no fit statistic of the static map names.
:func:`feedback_gain` measures it the cheap way: the linear ARX of the same terms against that
ARX with every output's ``y(k-1)`` fed back, both in guarded free run on the training records.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from ..data import Dataset
from ..metrics import fit_percent
from ..runtime.model import NarxModel
from ..runtime.structure import NarxStructure, Term
from .freerun import free_run
from .regressors import stack_matrices
from .varpro import fit_arx

__all__ = ["FeedbackGain", "feedback_gain", "arx_of_terms", "mean_free_run_fit"]


@dataclasses.dataclass(frozen=True)
class FeedbackGain:
    """Mean free-run fit (%, over outputs and records) of the static ARX and of the ARX with
    ``y(k-1)`` of every output fed back, on the training records."""

    static_fit: float
    fed_back_fit: float


def mean_free_run_fit(model: NarxModel, datasets: Sequence[Dataset]) -> float:
    """Mean guarded free-run fit (%) of ``model`` over its outputs and ``datasets`` (``-inf``
    for a run that is not finite)."""
    fits: list[float] = []
    with np.errstate(all="ignore"):
        for ds in datasets:
            yhat, _ = free_run(model, ds)
            y = ds.matrix(model.structure.outputs)
            f = np.atleast_1d(fit_percent(y, yhat))
            fits.extend(float(v) if math.isfinite(v) else -math.inf for v in f)
    return float(np.mean(fits)) if fits else -math.inf


def arx_of_terms(datasets: Sequence[Dataset], structure: NarxStructure, ts: float) -> NarxModel:
    """The linear ARX (one rule, least squares) of ``structure``'s terms on ``datasets``."""
    X, Y = stack_matrices(datasets, structure)
    first = datasets[0]
    return NarxModel(
        name="arx", structure=structure, params=fit_arx(X, Y), sample_time=ts,
        lower=X.min(axis=0), upper=X.max(axis=0),
        initial_outputs=np.array([float(first[s][0]) for s in structure.outputs]),
        units={}, output_lower=Y.min(axis=0), output_upper=Y.max(axis=0),
    )


def feedback_gain(model: NarxModel, datasets: Sequence[Dataset]) -> FeedbackGain | None:
    """Free-run fits of the static ARX of ``model``'s terms and of it with ``y(k-1)`` fed back.

    Parameters
    ----------
    model : NarxModel
        A trained model; its structure, sample time and ARX baseline are used.
    datasets : sequence of Dataset
        Its training records.

    Returns
    -------
    FeedbackGain or None
        ``None`` when the structure already feeds an output back, or the records leave too few
        rows for the larger ARX.
    """
    st = model.structure
    if st.feeds_back or not datasets:
        return None
    extra = tuple(Term(s, 1) for s in st.outputs)
    wider = NarxStructure(st.inputs, st.outputs, tuple(st.terms) + extra)
    rows = sum(max(ds.n_samples - wider.max_lag, 0) for ds in datasets)
    if rows <= 2 * (len(wider.terms) + 1):
        return None
    ts = float(model.sample_time)
    # the static side is the model's own ARX baseline, when training gave it one
    static = model.arx_model() if model.arx is not None else arx_of_terms(datasets, st, ts)
    fed = arx_of_terms(datasets, wider, ts)
    return FeedbackGain(mean_free_run_fit(static, datasets), mean_free_run_fit(fed, datasets))
