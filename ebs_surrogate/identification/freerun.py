"""Free runs of a model over a record: where a run starts, the sample-rate check, a run resumed.

The guarded free run itself is :mod:`ebs_surrogate.runtime.narx`; this module drives it with the
inputs of a :class:`~ebs_surrogate.data.Dataset` (starting from the record's first samples when
it has the outputs) for ``predict``, ``evaluate``, training and the hints.
"""

from __future__ import annotations

import numpy as np

from ..data import Dataset, require_signals
from ..data.resampling import time_unit_hint
from ..errors import DataError
from ..runtime.narx import FreeRun, NarxModel, simulate_guarded
from ..units import distinct

__all__ = ["free_run", "free_run_guarded", "continue_free_run", "given_rows",
           "require_model_rate"]


def free_run_guarded(
    model: NarxModel, dataset: Dataset, *, clamp: bool = False, y0: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`free_run` that also returns where the free-run guard acted (bool per sample).

    Raises
    ------
    DataError
        If ``dataset`` lacks a model input or is sampled at another rate than the model (a
        NARX model's lags are samples: run at another rate it is another model).
    """
    st = model.structure
    require_signals(dataset, st.inputs, argument="model", what="model inputs")
    require_model_rate(model, dataset)
    U = dataset.matrix(st.inputs)
    if y0 is None and all(s in dataset for s in st.outputs):
        head = given_rows(model, dataset)
        if head > 1:
            # The record's first `max_lag` samples are the state a NARX free run starts from.
            return _run_from(model, U, dataset.matrix(st.outputs)[:head], clamp)
        y0 = np.array([dataset[s][0] for s in st.outputs])
    return simulate_guarded(model, U, y0=y0, clamp=clamp)


def given_rows(model: NarxModel, dataset: Dataset) -> int:
    """How many first rows of :func:`free_run` over ``dataset`` (without ``y0``) are given, not
    computed: the record's first ``max_lag`` samples when it has the outputs and the model
    feeds them back, else the initial outputs alone (1)."""
    st = model.structure
    if (st.feeds_back and st.max_lag > 1 and dataset.n_samples > st.max_lag
            and all(s in dataset for s in st.outputs)):
        return st.max_lag
    return 1


def require_model_rate(model: NarxModel, dataset: Dataset) -> None:
    """Refuse ``dataset`` if its sample time differs from the model's (by more than 1e-6)."""
    if dataset.n_samples < 2:
        return
    ts, tm = dataset.sample_time, model.sample_time
    if abs(ts - tm) > 1e-6 * tm:
        theirs, ours = distinct(ts, tm)
        hint = time_unit_hint(ts, tm)  # a time column in ms: resampling would stretch it
        raise DataError(
            f"{dataset.name or 'data'}: sample time {theirs} s differs from the model's {ours} s"
            f"{hint or f'; resample the data to {1.0 / tm:g} Hz (`rate`)'}",
            argument=None if hint else "rate")


def free_run(
    model: NarxModel, dataset: Dataset, *, clamp: bool = False, y0: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Free-run prediction of ``model`` driven by the inputs of ``dataset``.

    Where it starts:

    * from ``y0`` if given, with the inputs before the first sample held at their first value
      and the outputs at ``y0`` (how an FMU starts: it has no earlier samples);
    * else, when ``dataset`` has the output columns, from the record itself: its first
      ``max_lag`` input and output samples are the initial state (the history a NARX model
      remembers; MATLAB's ``sim`` and ``compare`` can take initial conditions from past data
      alike), and the run computes the outputs from sample ``max_lag`` on; the first
      ``max_lag`` rows of the result are the measured ones.  A record that does not start at
      rest would otherwise begin with a transient of the model's own making;
    * else from ``model.initial_outputs``, held before the start like ``y0``.

    Returns
    -------
    Y : ndarray of shape (n_samples, n_outputs)
    extrapolating : ndarray of bool, shape (n_samples,)
    """
    Y, flags, _ = free_run_guarded(model, dataset, clamp=clamp, y0=y0)
    return Y, flags


def continue_free_run(
    model: NarxModel, U: np.ndarray, Y_head: np.ndarray, *, clamp: bool = False
) -> np.ndarray:
    """The free run of ``model`` over inputs ``U`` whose first outputs are already known.

    Parameters
    ----------
    model : NarxModel
    U : ndarray of shape (n_samples, n_inputs)
    Y_head : ndarray of shape (k0, n_outputs), k0 >= 1
        ``Y[:k0]`` of a run of this model over ``U`` (for instance the part of another run
        before the first sample where the two can differ).

    Returns
    -------
    ndarray of shape (n_samples, n_outputs)
        ``Y_head`` followed by the outputs :func:`~ebs_surrogate.runtime.narx.simulate_guarded`
        computes from sample ``k0`` on: the state at ``k0`` is rebuilt from the last ``max_lag``
        inputs and outputs, which is all a NARX free run remembers, so the result equals the run
        from sample 0 bit for bit.
    """
    return _run_from(model, U, Y_head, clamp)[0]


def _run_from(model: NarxModel, U: np.ndarray, Y_head: np.ndarray, clamp: bool
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`continue_free_run` with the flags of :func:`free_run_guarded` (False on the head)."""
    k0, n = Y_head.shape[0], U.shape[0]
    if k0 < 2:  # no step taken yet: nothing to rebuild
        return simulate_guarded(model, U, y0=Y_head[0], clamp=clamp)
    lag = model.structure.max_lag
    run = FreeRun(model, clamp=clamp, y0=Y_head[0])
    # Before Y[k0] is computed the histories hold u(k0 - 2), ... and y(k0 - 1), ... newest first;
    # samples before the start repeat the first input and the initial outputs.
    run.resume([U[max(k0 - 2 - i, 0)] for i in range(lag)],
               [Y_head[max(k0 - 1 - i, 0)] for i in range(lag)])
    Y = np.empty((n, Y_head.shape[1]))
    Y[:k0] = Y_head
    flags = np.zeros(n, dtype=bool)
    guarded = np.zeros(n, dtype=bool)
    ulist = U.tolist()
    step = run.step_values  # the unchecked step of simulate_guarded: the same arithmetic
    for k in range(k0, n):
        Y[k] = step(ulist[k - 1])
        flags[k] = run.extrapolating
        guarded[k] = run.guarded
    return Y, flags, guarded
