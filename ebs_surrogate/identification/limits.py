"""Output floors: a lower saturation of the outputs no term feeds back, by least squares.

A TSK model blends local linear models smoothly, so it cannot reproduce a hard physical limit:
a chamber pressure held at its cavitation pressure while the plunger retracts faster than the
fluid returns comes out as a dip of a bar or more below it.  A *saturation* of the output is
the structure that says it (the same idea as the saturation output nonlinearity of a
Hammerstein-Wiener model).  Its limits are estimated from the training records, not set by
hand:

1. free-run the trained model (guarded) over every training record;
2. for each output that no regressor term feeds back (only for those: a limit then changes that
   output alone, never the recursion), find the lower limit ``c`` that minimises
   ``sum (y - max(yhat, c))^2`` over all training samples -- an exact scan over the sorted
   ``yhat``, since the cost is quadratic in ``c`` between two of them;
3. keep the limit only if a likelihood-ratio test with Gaussian errors accepts the extra
   parameter at the 0.1 % level: ``n ln(SSE_without / SSE_with) > 10.83`` (the 99.9 % point
   of chi-squared with one degree of freedom), over the ``n`` training samples.

Only lower limits are estimated.  The same scan finds upper limits too, but where the data
simply end (the highest pressure a record reached, 192 bar on one of our seeds) rather than
where the plant saturates, and a ceiling there stops the model from reaching the pressures
just above its data that a closed-loop step to the top of the range asks for.  A floor that
a plant is driven into and held at (a cavitating chamber, an empty tank) is what the data of
a hard retraction show.  The model file and both FMU runtimes take upper limits as well.

Free-run errors are correlated, so the test is optimistic about the information in ``n``
samples; a limit it keeps still only acts where the model's free run went beyond what the
measured data show on average, which is where the model was wrong.  The free run applies the
limits (:mod:`ebs_surrogate.runtime.narx`) and every report counts the samples they held.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..data import Dataset
from ..runtime.narx import NarxModel
from .regressors import free_run_guarded

__all__ = ["LR_CRITICAL", "lower_limit", "estimate_limits"]

#: Likelihood-ratio threshold for keeping a limit: chi-squared, one degree of freedom, 0.1 %.
LR_CRITICAL = 10.83


def lower_limit(y: np.ndarray, yhat: np.ndarray) -> tuple[float, float]:
    """The lower limit ``c`` of ``yhat`` with the least ``sum (y - max(yhat, c))^2``.

    Parameters
    ----------
    y, yhat : ndarray of shape (n,)
        Measured and predicted output (finite).

    Returns
    -------
    c : float
        The limit (``-inf`` when no limit lowers the cost).
    gain : float
        How much the limit lowers the sum of squared errors (0 without a limit).
    """
    order = np.argsort(yhat, kind="stable")
    ys, hs = y[order], yhat[order]
    n = ys.size
    if n == 0:
        return -math.inf, 0.0
    # With the i lowest predictions held at c (c between hs[i-1] and hs[i]) the cost is
    # sum_{<i} (y - c)^2 + sum_{>=i} (y - yhat)^2, least at c = mean of those y, clipped.
    i = np.arange(1, n + 1)
    cy = np.cumsum(ys)
    mean = cy / i
    upper = np.append(hs[1:], np.inf)
    c = np.minimum(np.maximum(mean, hs), upper)
    dev = np.cumsum(_running_sq_dev(ys, mean))
    held = dev + i * (mean - c) ** 2  # sum_{<i} (y - c)^2
    r2 = (ys - hs) ** 2
    rest = np.append(np.cumsum(r2[::-1])[::-1][1:], 0.0)  # sum_{>=i} (y - yhat)^2
    gain = float(np.sum(r2)) - (held + rest)
    best = int(np.argmax(gain))
    if not gain[best] > 0:
        return -math.inf, 0.0
    return float(c[best]), float(gain[best])


def _running_sq_dev(ys: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """Increments whose cumulative sum is ``sum_{k<=i} (ys_k - mean_i)^2`` (Welford)."""
    prev = np.concatenate([[ys[0]], mean[:-1]])
    return (ys - prev) * (ys - mean)


def estimate_limits(
    model: NarxModel, datasets: Sequence[Dataset], runs: Sequence[np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Lower limits of the outputs no term feeds back, from the free run on ``datasets``.

    ``runs`` are the model's guarded free-run outputs over ``datasets`` (without limits), when
    the caller has them already.

    Returns
    -------
    (lower, upper) or None
        Per output ``-inf`` where there is no limit; ``upper`` is all ``inf`` (see the module
        docstring); ``None`` when no output gets one (a static map, or no limit passes the test
        of the module docstring).
    """
    st = model.structure
    if not st.feeds_back:
        return None
    fed = {sig for t in st.terms for sig, _, _ in t.parts() if sig in st.outputs}
    free = [j for j, name in enumerate(st.outputs) if name not in fed]
    if not free:
        return None
    if runs is None:
        runs = [free_run_guarded(model, ds)[0] for ds in datasets]
    Y = np.vstack([ds.matrix(st.outputs) for ds in datasets])
    Yhat = np.vstack(runs)
    n_y = len(st.outputs)
    lo, hi = np.full(n_y, -np.inf), np.full(n_y, np.inf)
    for j in free:
        y, yh = Y[:, j], Yhat[:, j]
        if not np.all(np.isfinite(yh)):
            continue
        c, gain = lower_limit(y, yh)
        if _accepted(y, yh, gain):
            lo[j] = c
    if np.all(np.isinf(lo)):
        return None
    return lo, hi


def _accepted(y: np.ndarray, yhat: np.ndarray, gain: float) -> bool:
    sse = float(np.sum((y - yhat) ** 2))
    if not gain > 0:
        return False
    if not sse - gain > 0:
        return True
    return y.size * math.log(sse / (sse - gain)) > LR_CRITICAL
