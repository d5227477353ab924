"""Output floors: a lower saturation of the model's outputs, by least squares.

A TSK model blends local linear models smoothly, so it cannot reproduce a hard physical limit:
a chamber pressure held at its cavitation pressure while the plunger retracts faster than the
fluid returns comes out as a dip of a bar or more below it.  A *saturation* of the output is
the structure that says it (the same idea as the saturation output nonlinearity of a
Hammerstein-Wiener model).  Its limits are estimated from the training records, not set by
hand:

1. free-run the trained model (guarded) over every training record;
2. for each output, find the lower limit ``c`` that minimises ``sum (y - max(yhat, c))^2`` over
   all training samples -- an exact scan over the sorted ``yhat``, since the cost is quadratic
   in ``c`` between two of them;
3. keep the limit only if a likelihood-ratio test with Gaussian errors accepts the extra
   parameter at the 0.1 % level: ``n ln(SSE_without / SSE_with) > 10.83`` (the 99.9 % point
   of chi-squared with one degree of freedom), over the ``n`` training samples.

For an output that no term feeds back, the limit changes that output alone, so the run with it
is the run without it, clipped, and step 3 is exact.  For a fed-back output the free run feeds
the held value back (a cavitating chamber's pressure stays at its floor, and so does what the
model remembers of it), so the limit changes the recursion: its ``c`` from step 2 is only a
candidate, and ``SSE_with`` in step 3 is that of a new free run with the limit in place.  The
test is on the limited output alone, as for the others: the outputs it feeds move too (on the
brake actuator the volume's fits by up to 0.07 points, either way; ``docs/identification.md``).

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

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from ..data import Dataset
from ..errors import DataError
from ..runtime.narx import NarxModel, NarxStructure
from .freerun import free_run_guarded, given_rows

__all__ = ["LR_CRITICAL", "lower_limit", "estimate_limits", "fit_limits", "check_floor_outputs"]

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


Run = tuple[np.ndarray, np.ndarray, np.ndarray]  # outputs, extrapolating, guarded


def estimate_limits(
    model: NarxModel, datasets: Sequence[Dataset], runs: Sequence[np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Lower limits of the outputs of ``model``, from the free run on ``datasets``.

    ``runs`` are the model's guarded free-run outputs over ``datasets`` (without limits), when
    the caller has them already.

    Returns
    -------
    (lower, upper) or None
        Per output ``-inf`` where there is no limit; ``upper`` is all ``inf`` (see the module
        docstring); ``None`` when no output gets one (a static map, or no limit passes the test
        of the module docstring).
    """
    full = None if runs is None else [
        (np.asarray(r, dtype=float), np.zeros(len(r), bool), np.zeros(len(r), bool))
        for r in runs]
    return fit_limits(model, datasets, full)[0]


def check_floor_outputs(structure: NarxStructure, outputs: Sequence[str] | None) -> None:
    """Raise :class:`~ebs_surrogate.errors.DataError` if ``outputs`` names a non-output."""
    unknown = sorted(set(outputs or ()) - set(structure.outputs))
    if unknown:
        raise DataError(f"`floors`: {', '.join(unknown)} is not an output of the model "
                        f"({', '.join(structure.outputs)})", argument="floors")


def fit_limits(
    model: NarxModel, datasets: Sequence[Dataset], runs: Sequence[Run] | None = None,
    *, outputs: Sequence[str] | None = None,
) -> tuple[tuple[np.ndarray, np.ndarray] | None, list[Run]]:
    """:func:`estimate_limits`, and the guarded free runs over ``datasets`` with those limits.

    ``runs`` are :func:`~.freerun.free_run_guarded`'s results without limits, when the
    caller has them.  ``outputs`` names the outputs that may get a limit (fed back or not);
    by default those that no term feeds back.  Such an output is limited after the fact (the limit
    changes that output alone).  For a fed-back output the limit changes the recursion: its
    candidate (the same scan, on the run without it) is kept only if the free run *with* it
    passes the same test on that output.
    """
    st = model.structure
    runs = list(runs) if runs is not None else [free_run_guarded(model, ds) for ds in datasets]
    if not st.feeds_back:
        return None, runs
    fed = {sig for t in st.terms for sig, _, _ in t.parts() if sig in st.outputs}
    check_floor_outputs(st, outputs)
    allowed = set(st.outputs) - fed if outputs is None else set(outputs)
    Y = np.vstack([ds.matrix(st.outputs) for ds in datasets])
    n_y = len(st.outputs)
    lo, hi = np.full(n_y, -np.inf), np.full(n_y, np.inf)
    for j, name in enumerate(st.outputs):
        if name not in allowed:
            continue
        Yhat = np.vstack([r[0] for r in runs])
        y, yh = Y[:, j], Yhat[:, j]
        if not np.all(np.isfinite(yh)):
            continue
        c, gain = lower_limit(y, yh)
        if name not in fed:
            if _accepted(y, yh, gain):
                lo[j] = c
            continue
        if not gain > 0:
            continue
        trial = lo.copy()
        trial[j] = c
        limited = dataclasses.replace(model, output_limits=(trial, hi))
        with np.errstate(all="ignore"):
            new = [free_run_guarded(limited, ds) for ds in datasets]
        Ynew = np.vstack([r[0] for r in new])
        if not np.all(np.isfinite(Ynew)):
            continue
        gain_run = float(np.sum((y - yh) ** 2) - np.sum((y - Ynew[:, j]) ** 2))
        if _accepted(y, yh, gain_run):
            lo, runs = trial, new
    if np.all(np.isinf(lo)):
        return None, runs
    # the first rows are the record's (or the initial outputs), which no limit holds
    heads = [given_rows(model, ds) for ds in datasets]
    clipped = [(np.concatenate([y[:h], np.maximum(y[h:], lo)]), f, g)
               for (y, f, g), h in zip(runs, heads, strict=True)]
    return (lo, hi), clipped


def _accepted(y: np.ndarray, yhat: np.ndarray, gain: float) -> bool:
    sse = float(np.sum((y - yhat) ** 2))
    if not gain > 0:
        return False
    if not sse - gain > 0:
        return True
    return y.size * math.log(sse / (sse - gain)) > LR_CRITICAL
