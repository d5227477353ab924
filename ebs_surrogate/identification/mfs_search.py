"""The ``--mfs auto`` search: membership functions per term, chosen on free-run error."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence

from ..data import Dataset
from ..errors import ConvergenceWarning
from ..runtime.narx import NarxModel, NarxStructure
from .evaluation import free_run_score
from .fitchecks import check_size
from .identify import TrainingSettings, placeholder_params, train_model
from .mfs_default import RULE_BUDGET
from .regressors import stack_matrices
from .training import fit_canfis

__all__ = ["select_mfs"]


def select_mfs(
    datasets: Sequence[Dataset],
    structure: NarxStructure,
    *,
    validation: Sequence[Dataset] = (),
    budget: int = RULE_BUDGET,
    max_mfs: int = 4,
    max_iter: int = 8,
    sim_max_iter: int = 3,
    callback: Callable[[tuple[int, ...], float], None] | None = None,
) -> tuple[int, ...]:
    """Choose the MFs per term greedily on free-run error, within a rule budget (``--mfs auto``).

    Start from one MF on every term (the ARX).  Each round tries one more MF on each term in
    turn (up to ``max_mfs``, keeping at most ``budget`` rules), trains every candidate as a
    short version of the final fit (GCV shrinkage; ``max_iter`` one-step LM iterations, then,
    with fed-back outputs, ``sim_max_iter`` output-error iterations of the simulation focus)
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
        name="candidate", structure=structure, params=placeholder_params(structure, (1,) * d),
        sample_time=float(datasets[0].sample_time), lower=X.min(axis=0), upper=X.max(axis=0),
        initial_outputs=Y[0], output_lower=Y.min(axis=0), output_upper=Y.max(axis=0),
    )
    score = free_run_score(shell, list(validation) or list(datasets))

    def fit_score(n_mfs: tuple[int, ...]) -> float:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            if not structure.feeds_back:
                res = fit_canfis(X, Y, n_mfs, max_iter=max_iter, focus="prediction")
                return score(res.params)
            # the focus the model is trained with: a one-step proxy ranked partitions by what
            # the free run does not use (4 of 8 outside systems got worse than the default)
            model, _ = train_model(
                datasets, structure,
                TrainingSettings(n_mfs=n_mfs, max_iter=max_iter, sim_max_iter=sim_max_iter,
                                 ridge="gcv", focus="simulation", floors=False),
                name="candidate")
        return score(model.params)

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
