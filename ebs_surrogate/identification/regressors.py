"""Regressor structures: which signals and lags feed a model (presets, terms a user writes) and
the training matrices of the structure's regressors.

Free runs of a model over a record are :mod:`.freerun`, the membership functions per term
:mod:`.mfs_default`; their public names are re-exported here.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from ..data import Dataset, require_signals
from ..errors import DataError
from ..runtime.narx import NarxStructure, Term
from .freerun import (
    continue_free_run,
    free_run,
    free_run_guarded,
    given_rows,
    require_model_rate,
)
from .mfs_default import RULE_BUDGET, default_mfs, resolve_mfs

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
