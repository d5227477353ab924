"""Blocked cross-validation folds of the training records: data a choice can be made on.

Without validation records, the simulation focus chooses its shrinkage weight by blocked
five-fold cross-validation of the free run (:func:`.training.fit_canfis` with ``folds``): the
records are cut into consecutive blocks of predicted samples, and block ``g`` (counted over all
records) belongs to fold ``g mod 5``.  Each candidate weight is fitted five times, each time
without one fold, and scored by the free run over the fold it did not see; a held-out block is
run free from the ``max_lag`` measured samples before it.  Interleaved blocks rather than five
slices of the record keep every fit's data spread over the record's whole operating range, and
every sample is held out exactly once.

Rows are those of the series-parallel matrices of the records, stacked
(:func:`.regressors.stack_matrices`): row ``r`` of a record is its predicted sample
``max_lag + r``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..runtime.canfis import FloatArray

__all__ = ["N_FOLDS", "MIN_BLOCKS", "MIN_BLOCK_LAGS", "block_folds", "held_records"]

#: Folds of the blocked cross-validation.
N_FOLDS = 5
#: Blocks wanted at least (one per fold): shorter records get shorter blocks, down to
#: :data:`MIN_BLOCK_LAGS` times the largest lag.
MIN_BLOCKS = 5
MIN_BLOCK_LAGS = 10


def block_folds(lengths: Sequence[int], max_lag: int, window: int) -> tuple[np.ndarray, int]:
    """The fold of every row of the stacked series-parallel matrices (module docstring).

    Parameters
    ----------
    lengths : sequence of int
        Samples of each training record.
    max_lag : int
        Largest lag of the structure.
    window : int
        Free-run window of the simulation focus: the longest block.

    Returns
    -------
    folds : ndarray of int
        Fold ``0 .. N_FOLDS - 1`` of each row; all ``-1`` when the records have too few
        predicted samples for :data:`MIN_BLOCKS` blocks of :data:`MIN_BLOCK_LAGS` times
        ``max_lag`` samples.
    block : int
        Predicted samples per block (0 when there are no folds).
    """
    counts = [max(0, int(n) - max_lag) for n in lengths]
    n_pred = sum(counts)
    folds = np.full(n_pred, -1, dtype=np.int64)
    block = min(int(window), n_pred // MIN_BLOCKS)
    if block < max(1, MIN_BLOCK_LAGS * max_lag):
        return folds, 0
    g = 0
    offset = 0
    for count in counts:
        for start in range(0, count, block):
            folds[offset + start: offset + min(count, start + block)] = g % N_FOLDS
            g += 1
        offset += count
    return folds, block


def held_records(
    records: Sequence[tuple[FloatArray, FloatArray]], max_lag: int, mask: np.ndarray,
) -> list[tuple[FloatArray, FloatArray]]:
    """The runs of held-out rows as records ``(U, Y)``, each with its ``max_lag`` history."""
    out = []
    offset = 0
    for u, y in records:
        count = max(0, u.shape[0] - max_lag)
        rows = mask[offset: offset + count]
        offset += count
        edges = np.flatnonzero(np.diff(np.concatenate([[0], rows.astype(np.int8), [0]])))
        for a, b in zip(edges[::2], edges[1::2], strict=True):
            out.append((u[a: b + max_lag], y[a: b + max_lag]))
    return out
