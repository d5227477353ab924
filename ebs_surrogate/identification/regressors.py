"""Regressor structures: which signals and lags feed a model; training matrices; free-run runs."""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from ..data import Dataset, require_signals
from ..data.resampling import time_unit_hint
from ..errors import DataError
from ..runtime.narx import FreeRun, NarxModel, NarxStructure, Term, simulate_guarded
from ..units import distinct

__all__ = [
    "Preset",
    "PRESETS",
    "plunger_gain",
    "servo_error_structure",
    "make_structure",
    "require_model_rate",
    "build_matrices",
    "stack_matrices",
    "free_run",
    "free_run_guarded",
    "continue_free_run",
    "given_rows",
    "RULE_BUDGET",
    "default_mfs",
    "resolve_mfs",
    "parse_term",
    "add_terms",
]

#: Rules the default partition and ``--mfs auto`` may use at most.
RULE_BUDGET = 32


@dataclass(frozen=True)
class Preset:
    """A named model configuration.

    Parameters
    ----------
    inputs, outputs : tuple of str
        Exogenous inputs and predicted outputs.
    input_lags, output_lags : tuple of int
        Lags (``>= 1``) applied to every input and to every fed-back output, for the plain
        structure of :func:`make_structure`.
    n_mfs : tuple of int
        Membership functions per regressor term, in term order.
    description : str
        One line for help texts and reports.
    floors : bool or tuple of str
        The outputs that get an output floor (:class:`~.identify.TrainingSettings`'s
        ``floors``; ``True``: those no term feeds back).
    servo_error : bool
        Replace the plain input terms by the servo error ``plunger_cmd(k-l) -
        actuator_volume(k-l) / a`` (``a``, cm3 per mm, the plunger area, fitted to the training
        data) and feed back only the volume (see :func:`servo_error_structure`).
    checked_terms : tuple of Term
        Terms appended to the structure (their MFs are the last of ``n_mfs``) that training
        keeps only when the model with them passes the closed-loop check; otherwise it trains
        again without them (:mod:`ebs_surrogate.closedloop.checked_fit`).
    """

    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    input_lags: tuple[int, ...]
    output_lags: tuple[int, ...]
    n_mfs: tuple[int, ...]
    description: str
    servo_error: bool = False
    floors: bool | tuple[str, ...] = True
    checked_terms: tuple[Term, ...] = ()

    def structure(self, datasets: Sequence[Dataset] = ()) -> NarxStructure:
        """The regressor structure of this preset (fitted gains come from ``datasets``)."""
        if self.servo_error:
            base = servo_error_structure(datasets, lags=self.input_lags)
        else:
            base = make_structure(self.inputs, self.outputs, self.input_lags, self.output_lags)
        return add_terms(base, self.checked_terms)


#: ``--preset`` choices of ``ebs-surrogate train``.
PRESETS: dict[str, Preset] = {
    # Exactly the paper: U1, U2 -> R1, R2, n = 4 Gaussian MFs per input, one-sample output delay,
    # no fed-back outputs (a static map from the driver's inputs to the actuator's state).
    "paper": Preset(
        inputs=("pedal_travel", "mc_pressure"),
        outputs=("actuator_volume", "actuator_pressure"),
        input_lags=(1,),
        output_lags=(),
        n_mfs=(4, 4),
        description="paper: pedal_travel, mc_pressure -> actuator_volume, actuator_pressure",
    ),
    # Closed-loop plant: plunger command -> pressure and volume.  See servo_error_structure.
    "actuator": Preset(
        inputs=("plunger_cmd",),
        outputs=("actuator_pressure", "actuator_volume"),
        input_lags=(1,),
        output_lags=(1, 2),
        n_mfs=(3, 4, 1, 1),
        description="actuator: plunger_cmd -> actuator_pressure, actuator_volume (NARX)",
        servo_error=True,
        # the chamber cavitates on hard releases: a floor the pressure is driven into
        floors=("actuator_pressure",),
        # the load the plunger feels; dropped when it lets the model stall in closed loop
        checked_terms=(Term("actuator_pressure", 1),),
    ),
}

CMD, VOLUME, PRESSURE = "plunger_cmd", "actuator_volume", "actuator_pressure"


def plunger_gain(datasets: Sequence[Dataset]) -> float:
    """Least-squares slope ``a`` of ``actuator_volume ~ a * plunger_cmd`` (cm3 per mm).

    The servo holds the plunger on its command except in transients, so the slope is the
    plunger area; it scales the servo-error regressor.
    """
    num = den = 0.0
    # One BLAS thread: a threaded dot product sums in an order that depends on the thread
    # count, and the gain (so the model file) must not.
    with threadpool_limits(limits=1, user_api="blas"):
        for ds in datasets:
            require_signals(ds, [CMD, VOLUME], argument="preset", what="preset actuator")
            num += float(np.dot(ds[CMD], ds[VOLUME]))
            den += float(np.dot(ds[CMD], ds[CMD]))
    if not den > 0:
        raise DataError("preset actuator: `plunger_cmd` is zero throughout the training data",
                        argument="preset")
    return num / den


def servo_error_structure(
    datasets: Sequence[Dataset], *, lags: Sequence[int] = (1,)
) -> NarxStructure:
    """The actuator model's regressors: the servo error and past volumes.

    Terms: ``e(k-l) = plunger_cmd(k-l) - actuator_volume(k-l) / a`` for each lag ``l`` (the
    preset: ``l = 1`` only), then ``actuator_volume(k-1)``, ``actuator_volume(k-2)``.  The servo
    error is the argument of the actuator's strongest nonlinearity, the motor speed limit that
    caps the plunger speed on fast applies and hard releases; the volume is the argument of the
    pressure-volume curve.  The chamber pressure is not among these terms: with the valves
    open it follows the volume (and its rate) within a few ms.  The actuator preset feeds it
    back as one more term with one MF (:attr:`Preset.checked_terms`): it lets the volume feel
    the load, which gave better closed-loop fidelity on most seeds, but let one model stall at
    74 bar on a step to 180 bar, so training drops it when the closed-loop check flags the
    model (``docs/identification.md``, "The fed-back pressure").

    Why one servo-error lag: records made in closed loop have smooth commands, so ``e(k-1)``
    and ``e(k-2)`` move together and the data fix only the sum of their weights.  With both as
    terms, the fits put 5 to 21 bar/mm (seed-dependent, of either sign) on their difference,
    i.e. on how the pressure answers a command that changes from one sample to the next; the
    reference plant answers with 0.25 bar/mm (its plunger hardly moves in 1 ms).  A boost
    controller excites exactly that direction: with validation fits of 97-98 %, the seed-4
    model ran away to -97 bar on a step to 50 bar, and the seed-0 model trained with
    ``--ridge 0.01`` fell into a two-sample limit cycle with the controller.  With ``e(k-1)``
    alone the answer is 0 to 1.4 bar/mm and no model of seeds 0-6 with the preset's MFs ran
    away; other MF counts still can (``docs/identification.md``, "The actuator structure and
    the closed loop").
    """
    a = plunger_gain(datasets) if datasets else 0.38
    terms = [Term(CMD, int(lag), ((VOLUME, int(lag), -1.0 / a),)) for lag in lags]
    terms += [Term(VOLUME, 1), Term(VOLUME, 2)]
    return NarxStructure((CMD,), (PRESSURE, VOLUME), tuple(terms))


def make_structure(
    inputs: Sequence[str],
    outputs: Sequence[str],
    input_lags: Sequence[int] = (1,),
    output_lags: Sequence[int] = (),
) -> NarxStructure:
    """Build a structure in which every input has ``input_lags`` and every output ``output_lags``.

    Terms are ordered input by input (each with its lags), then output by output.
    """
    terms = [Term(s, int(lag)) for s in inputs for lag in input_lags]
    terms += [Term(s, int(lag)) for s in outputs for lag in output_lags]
    try:
        return NarxStructure(tuple(inputs), tuple(outputs), tuple(terms))
    except ValueError as exc:
        raise DataError(str(exc)) from None


def build_matrices(dataset: Dataset, structure: NarxStructure) -> tuple[np.ndarray, np.ndarray]:
    """Series-parallel training matrices from measured data.

    Parameters
    ----------
    dataset : Dataset
        Must contain every input and output of ``structure``.
    structure : NarxStructure
        Regressor terms.

    Returns
    -------
    X : ndarray of shape (n_samples - max_lag, n_terms)
        ``X[i, t] = signal_t(k - lag_t)`` with ``k = max_lag + i``.
    Y : ndarray of shape (n_samples - max_lag, n_outputs)
        Measured outputs at ``k``.
    """
    require_signals(dataset, list(structure.inputs) + list(structure.outputs),
                    argument="structure")
    lag = structure.max_lag
    n = dataset.n_samples
    if n <= lag:
        raise DataError(f"{dataset.name or 'data'}: {n} samples, need more than {lag}")
    cols = []
    for term in structure.terms:
        col = dataset[term.signal][lag - term.lag : n - term.lag]
        if term.plus:
            with np.errstate(over="ignore", invalid="ignore"):
                for sig, tlag, gain in term.plus:
                    col = col + gain * dataset[sig][lag - tlag : n - tlag]
            bad = np.flatnonzero(~np.isfinite(col))
            if bad.size:
                raise DataError(
                    f"{dataset.name or 'data'}: term `{term.name}` is {col[bad[0]]} at sample "
                    f"{lag + int(bad[0])} (its gains times the data leave the doubles); give "
                    "gains that keep the term finite", argument="term")
        cols.append(col)
    X = np.column_stack(cols)
    Y = np.column_stack([dataset[s][lag:] for s in structure.outputs])
    return X, Y


def stack_matrices(
    datasets: Sequence[Dataset], structure: NarxStructure
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`build_matrices` for several records, stacked (lags never cross records)."""
    parts = [build_matrices(d, structure) for d in datasets]
    return np.vstack([p[0] for p in parts]), np.vstack([p[1] for p in parts])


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


_PART = re.compile(
    r"\s*([+-])?\s*(?:(\d+(?:\.\d*)?(?:[eE][+-]?\d+)?|\.\d+(?:[eE][+-]?\d+)?)\s*\*\s*)?"
    r"([A-Za-z_][\w.]*)\s*\(\s*k\s*-\s*(\d+)\s*\)\s*"
)


def parse_term(text: str) -> Term:
    """Parse a regressor expression such as ``y(k-1) - y(k-2)`` or ``u(k-1) - 2.6*y(k-1)``.

    The first part must have gain 1 (it names the term's signal); further parts are added
    with their signed gains.

    Raises
    ------
    ValueError
        With a message naming the expression and what is wrong with it.
    """
    pos = 0
    parts: list[tuple[str, int, float]] = []
    src = text.strip()
    if not src:
        raise ValueError("empty term expression")
    while pos < len(src):
        mt = _PART.match(src, pos)
        if mt is None or mt.end() == pos:
            raise ValueError(
                f"term {text!r}: cannot read from {src[pos:]!r}; write parts like "
                "`signal(k-1)`, `- 0.5*signal(k-2)`"
            )
        sign, gain_s, sig, lag_s = mt.groups()
        if parts and sign is None:
            raise ValueError(f"term {text!r}: parts must be joined by + or -")
        gain = float(gain_s) if gain_s else 1.0
        if sign == "-":
            gain = -gain
        parts.append((sig, int(lag_s), gain))
        pos = mt.end()
    sig0, lag0, gain0 = parts[0]
    if gain0 != 1.0:
        raise ValueError(f"term {text!r}: the first part must have gain +1 (it names the term)")
    seen: set[tuple[str, int]] = set()
    for sig, lag, gain in parts:
        if gain == 0.0:
            raise ValueError(f"term {text!r}: the part {sig}(k-{lag}) has gain 0 and changes "
                             "nothing; leave it out")
        if (sig, lag) in seen:
            raise ValueError(f"term {text!r}: {sig}(k-{lag}) appears twice; write each "
                             "signal and lag once")
        seen.add((sig, lag))
    return Term(sig0, lag0, tuple(parts[1:]))


def add_terms(structure: NarxStructure, terms: Sequence[Term]) -> NarxStructure:
    """``structure`` with ``terms`` appended (checked like any structure).

    Raises
    ------
    DataError
        If a term names an unknown signal, has a lag below 1, or repeats a term.
    """
    try:
        return NarxStructure(structure.inputs, structure.outputs,
                             structure.terms + tuple(terms))
    except ValueError as exc:
        raise DataError(str(exc), argument="terms") from None
