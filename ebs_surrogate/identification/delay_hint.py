"""Does the input act later than ``u(k-1)``?  A dead-time check for ``train``'s report.

``train``'s default input lag is 1.  On a process whose input acts after a dead time of ``d``
samples, ``u(k-1)`` carries nothing of what drives ``y(k)``, and no partition makes up for it;
the cure is structural (``--input-lags d``).  :func:`delay_gain` looks for it the way an ARX
delay estimate does (MATLAB's ``delayest``): the linear ARX of the model's terms with every
input term moved to lag ``d``, for ``d = 1 ..`` :data:`MAX_DELAY`, by its one-step residual on
the training records; the best delay is then compared with lag 1 in guarded free run.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from ..data import Dataset
from ..runtime.model import NarxModel
from ..runtime.structure import NarxStructure, Term
from .feedback_hint import arx_of_terms, mean_free_run_fit
from .regressors import stack_matrices

__all__ = ["DelayGain", "delay_gain", "MAX_DELAY"]

#: Largest input delay tried, in samples.
MAX_DELAY = 30


@dataclasses.dataclass(frozen=True)
class DelayGain:
    """The best input delay of the linear ARX and its mean free-run fit (%, over outputs and
    records) beside that of the ARX with the inputs at lag 1, on the training records."""

    delay: int
    delayed_fit: float
    lag1_fit: float


def _delayed(st: NarxStructure, d: int) -> NarxStructure:
    terms = tuple(Term(t.signal, d) if t.signal in st.inputs and not t.plus else t
                  for t in st.terms)
    return NarxStructure(st.inputs, st.outputs, terms)


def _sse(datasets: Sequence[Dataset], st: NarxStructure) -> float:
    X, Y = stack_matrices(datasets, st)
    A = np.column_stack([X, np.ones(X.shape[0])])
    coef, *_ = np.linalg.lstsq(A, Y, rcond=None)
    r = Y - A @ coef
    return float(np.sum(r * r))


def delay_gain(model: NarxModel, datasets: Sequence[Dataset]) -> DelayGain | None:
    """The ARX's best input delay on the training records, when it is not 1.

    Applies to a structure with fed-back outputs whose input terms are the plain ``u(k-1)`` of
    every input (``train``'s default lags), scored on the records longer than the longest
    delay (the others are left out); ``None`` otherwise, and when lag 1 or :data:`MAX_DELAY`
    (the edge of the search: no estimate) has the lowest one-step residual.  A static map is
    left out: there a later input stands in for the dynamics a fed-back output would carry
    (``feedback_hint`` says so).
    """
    st = model.structure
    plain = [t for t in st.terms if t.signal in st.inputs]
    if (not st.feeds_back or not plain or any(t.plus or t.lag != 1 for t in plain)
            or {t.signal for t in plain} != set(st.inputs) or not datasets):
        return None
    longest = max(MAX_DELAY, st.max_lag)
    datasets = [ds for ds in datasets if ds.n_samples > longest]  # the longest delay fits
    if sum(ds.n_samples - longest for ds in datasets) <= 4 * (len(st.terms) + 1):
        return None
    with np.errstate(all="ignore"):
        sse = [_sse(datasets, _delayed(st, d)) for d in range(1, MAX_DELAY + 1)]
    best = int(np.nanargmin(sse)) + 1 if np.any(np.isfinite(sse)) else 1
    if best in (1, MAX_DELAY):
        return None
    ts = float(model.sample_time)
    delayed = arx_of_terms(datasets, _delayed(st, best), ts)
    lag1 = model.arx_model() if model.arx is not None else arx_of_terms(datasets, st, ts)
    return DelayGain(best, mean_free_run_fit(delayed, datasets), mean_free_run_fit(lag1, datasets))
