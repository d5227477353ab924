"""How many membership functions each regressor term gets: the default partition, or the counts
a user gave (one for all, or one per term), and how much of a term's range the data fill.

``--mfs auto`` (choosing the counts on validation data) is :mod:`.mfs_search`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..errors import DataError
from ..runtime.narx import NarxStructure

__all__ = ["RULE_BUDGET", "COVERAGE_BINS", "MIN_COVERAGE", "term_coverage", "default_mfs",
           "resolve_mfs"]

#: Rules the default partition and ``--mfs auto`` may use at most.
RULE_BUDGET = 32
#: A term's training values are binned into this many equal bins over its range ...
COVERAGE_BINS = 100
#: ... and a term whose values fill fewer than this share of them holds data at a few levels
#: only: most of its range has none, and a partition there is fixed by no data (measured: 9 %
#: for a heater held at 11 levels; 70-100 % for multisines, PRBS with random amplitudes,
#: random holds and every record of the reference plant).
MIN_COVERAGE = 0.2


def term_coverage(X: np.ndarray) -> np.ndarray:
    """Share of :data:`COVERAGE_BINS` equal bins over each column's range that hold a value
    (1 for a constant column, and for every column of fewer rows than bins: there even values
    spread over the whole range fill few, and the model's size is the matter, which ``train``
    reports by the number of samples per parameter)."""
    out = np.ones(X.shape[1])
    if X.shape[0] < COVERAGE_BINS:
        return out
    for j in range(X.shape[1]):
        lo, hi = float(np.min(X[:, j])), float(np.max(X[:, j]))
        if hi > lo:
            counts, _ = np.histogram(X[:, j], bins=COVERAGE_BINS, range=(lo, hi))
            out[j] = float(np.mean(counts > 0))
    return out


def default_mfs(structure: NarxStructure, budget: int = RULE_BUDGET,
                coverage: Sequence[float] | np.ndarray | None = None) -> tuple[int, ...]:
    """The default partition: 2 MFs on each signal's most recent terms, 1 on the rest, at most
    ``budget`` rules.

    A signal's most recent terms are those of its smallest lag (lag 1, or the dead time of an
    input whose lags start later, e.g. ``--input-lags 7,8,9``).  Those of fed-back outputs come
    first (the state, where most plant nonlinearities live), then those of inputs, each in term
    order; a term gets 2 MFs while the rule count stays within ``budget``.  Every other term
    gets 1 MF (it enters the local linear models only).  The partition thus grows with the
    number of signals, never with the lags.  With ``coverage`` (:func:`term_coverage` of the
    training regressors), a term whose values fill less than :data:`MIN_COVERAGE` of its range
    gets 1 MF too: the data, held at a few levels, cannot shape a partition between them.
    """
    terms = structure.terms
    first = {sig: min(t.lag for t in terms if t.signal == sig) for sig in {t.signal for t in terms}}
    recent = [i for i, t in enumerate(terms) if t.lag == first[t.signal]
              and (coverage is None or coverage[i] >= MIN_COVERAGE)]
    order = [i for i in recent if terms[i].signal in structure.outputs]
    order += [i for i in recent if terms[i].signal in structure.inputs]
    n = [1] * len(terms)
    rules = 1
    for i in order:
        if rules * 2 <= budget:
            n[i] = 2
            rules *= 2
    return tuple(n)


def resolve_mfs(
    structure: NarxStructure,
    n_mfs: int | Sequence[int] | None = None,
    *,
    base: Sequence[int] | None = None,
) -> tuple[int, ...]:
    """Membership functions per term of ``structure`` from what a user gave.

    Parameters
    ----------
    structure : NarxStructure
        Regressor terms.
    n_mfs : int, sequence of int or None
        ``None``: ``base``, else :func:`default_mfs`.  One number (an int or a sequence of
        one): that many MFs on every term ``base`` partitions (has more than 1 MF in), or on
        every term without ``base``.  Several numbers: one per term, in term order.
    base : sequence of int, optional
        MFs per term of a preset (its ``n_mfs``, with 1 for terms added to it).

    Returns
    -------
    tuple of int
        MFs per term, in term order.

    Raises
    ------
    DataError
        Naming ``n_mfs`` if there are several numbers but not one per term, or a number is
        below 1.
    """
    d = len(structure.terms)
    if n_mfs is None:
        return tuple(int(n) for n in base) if base is not None else default_mfs(structure)
    values = [int(n_mfs)] if isinstance(n_mfs, int) else [int(n) for n in n_mfs]
    if not values or any(n < 1 for n in values):
        raise DataError(f"n_mfs: membership functions must be >= 1, got {values}",
                        argument="n_mfs")
    if len(values) == 1:
        if base is not None:
            return tuple(values[0] if n > 1 else 1 for n in base)
        return (values[0],) * d
    if len(values) != d:
        raise DataError(
            f"n_mfs: {len(values)} values for {d} regressor terms "
            f"({', '.join(structure.term_names())})", argument="n_mfs"
        )
    return tuple(values)
