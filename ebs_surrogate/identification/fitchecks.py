"""Argument checks of the CANFIS fit and the size limit applied before anything is allocated."""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import DataError
from ..runtime.canfis import FloatArray
from .blockqr import CHUNK

__all__ = ["MAX_RULES", "MEMORY_BUDGET", "check_array", "check_n_mfs", "check_options",
           "check_size", "is_number_at_least_0", "n_parameters", "physical_memory",
           "sample_memory", "validate_fit_args"]


def check_array(name: str, a: Any) -> FloatArray:
    """``a`` as a 2-D float array; refused, naming ``name``, if not numeric, not 2-D or not
    finite everywhere."""
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DataError(f"`{name}` must be a numeric array: {exc}") from exc
    if arr.ndim != 2:
        raise DataError(f"`{name}` has shape {arr.shape}, expected a 2-D array (N, columns)")
    bad = ~np.isfinite(arr)
    if bad.any():
        row, col = (int(v) for v in np.argwhere(bad)[0])
        what = "NaN" if np.isnan(arr[row, col]) else "inf"
        raise DataError(
            f"`{name}` contains {what} at row {row}, column {col} "
            f"({int(bad.sum())} non-finite values in total)"
        )
    return arr


def check_n_mfs(n_mfs: int | Sequence[int], d: int) -> tuple[int, ...]:
    """MFs per input column: one integer for all ``d`` columns, or ``d`` of them; each >= 1."""
    seq = [n_mfs] * d if isinstance(n_mfs, int | np.integer) else list(n_mfs)
    if len(seq) != d:
        raise DataError(f"`n_mfs` has length {len(seq)}, expected {d} (one per input column)",
                        argument="n_mfs")
    for i, n in enumerate(seq):
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise DataError(f"`n_mfs[{i}]` must be an integer >= 1, got {n!r}", argument="n_mfs")
    return tuple(int(n) for n in seq)


def is_number_at_least_0(value: Any) -> bool:
    """True for a finite real number >= 0 (a numpy scalar too; not a bool)."""
    return (isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)
            and math.isfinite(value) and float(value) >= 0)


def check_options(
    max_iter: Any, tol: Any, gtol: Any, ridge: Any, min_width_fraction: Any, *,
    ridge_words: tuple[str, ...] = ("gcv", "holdout"),
) -> None:
    """Refuse a training option of the wrong type or value (before any data is looked at).

    ``ridge_words``: the words ``ridge`` may be besides a number (the estimator has no
    ``"holdout"``).

    Raises
    ------
    DataError
        Naming the option (``argument``), what it allows and the value given.
    """
    if isinstance(max_iter, bool) or not isinstance(max_iter, numbers.Integral) or max_iter < 0:
        raise DataError(f"`max_iter` must be an integer >= 0, got {max_iter!r}",
                        argument="max_iter")
    for name, val in (("tol", tol), ("gtol", gtol)):
        if not is_number_at_least_0(val):
            raise DataError(f"`{name}` must be a finite number >= 0, got {val!r}", argument=name)
    if not (isinstance(ridge, str) and ridge in ridge_words) and not is_number_at_least_0(ridge):
        words = ", ".join(f"'{w}'" for w in ridge_words)
        raise DataError(f"`ridge` must be {words} or a finite number >= 0, got {ridge!r}",
                        argument="ridge")
    if not (is_number_at_least_0(min_width_fraction) and 0 < min_width_fraction < 1):
        raise DataError(f"`min_width_fraction` must be in (0, 1), got {min_width_fraction!r}",
                        argument="min_width_fraction")


def validate_fit_args(
    X: Any, Y: Any, n_mfs: int | Sequence[int], X_val: Any, Y_val: Any,
    max_iter: int, tol: float, gtol: float, ridge: float | str, min_width_fraction: float,
) -> tuple[FloatArray, FloatArray, tuple[int, ...], FloatArray | None, FloatArray | None]:
    """Check the arguments of a fit before any work: the options, the arrays' shapes and
    values, no constant column of ``X``, the size (:func:`check_size`), enough samples for
    ``ridge=0``, and ``X_val`` with ``Y_val``.  Returns ``X``, ``Y``, the MFs per column,
    ``X_val`` and ``Y_val`` as float arrays (the last two None when not given).

    Raises
    ------
    DataError
        Naming the argument at fault.
    """
    check_options(max_iter, tol, gtol, ridge, min_width_fraction)
    Xa = check_array("X", X)
    Ya = check_array("Y", Y)
    n, d = Xa.shape
    if Ya.shape[0] != n:
        raise DataError(f"`Y` has shape {Ya.shape}, expected ({n}, {Ya.shape[1]})")
    m = Ya.shape[1]
    if d < 1 or m < 1:
        raise DataError(f"`X` and `Y` need at least one column; got {Xa.shape} and {Ya.shape}")
    nm = check_n_mfs(n_mfs, d)
    span = Xa.max(axis=0) - Xa.min(axis=0) if n else np.zeros(d)
    for i in range(d):
        if not span[i] > 0:
            raise DataError(
                f"`X` column {i} is constant (value {float(Xa[0, i])!r}); "
                "drop it, it cannot be partitioned by membership functions"
            )
    check_size(nm, d, m, n)
    r = math.prod(nm)
    n_par = r * (d + 1) * m + 2 * sum(nm)
    if ridge == 0 and (n * m < n_par or n < r * (d + 1)):
        raise DataError(
            f"`X` has {n} samples but the model with n_mfs={nm} has {n_par} parameters "
            f"({r} rules x {d + 1} consequent terms x {m} outputs + {2 * sum(nm)} premise "
            f"parameters); with `ridge=0` give at least "
            f"{max(r * (d + 1), math.ceil(n_par / m))} samples, use fewer membership "
            "functions, or regularise (`ridge='gcv'`)"
        )
    if (X_val is None) != (Y_val is None):
        raise DataError("`X_val` and `Y_val` must be given together")
    Xv = Yv = None
    if X_val is not None:
        Xv = check_array("X_val", X_val)
        Yv = check_array("Y_val", Y_val)
        if Xv.shape[1] != d:
            raise DataError(f"`X_val` has shape {Xv.shape}, expected ({Xv.shape[0]}, {d})")
        if Yv.shape != (Xv.shape[0], m):
            raise DataError(f"`Y_val` has shape {Yv.shape}, expected ({Xv.shape[0]}, {m})")
        if Xv.shape[0] == 0:
            raise DataError("`X_val` has no rows")
    return Xa, Ya, nm, Xv, Yv


#: Largest number of rules a model may have (a grid of 4096 rules is already far beyond what
#: any data set here can support; larger grids are refused before anything is allocated).
MAX_RULES = 4096


#: Working memory the training may plan for, in bytes.
MEMORY_BUDGET = 4 * 1024**3
#: Share of the machine's memory the arrays that grow with the record may take.
MEMORY_SHARE = 0.8


def sample_memory(p: int) -> int:
    """Bytes per training sample beyond the blocks of :func:`check_size`: the records, their
    regressors and firing, the free runs and their sensitivities.

    Measured (peak RSS of ``train``, simulation focus, 0.3 and 1.2 million samples, less the
    interpreter's): 620 B per sample with 20 parameters, 1350 with 44, 1520 with 64; this
    formula gives 720, 1300 and 1800.
    """
    return 8 * (32 + 3 * p)


def physical_memory() -> int | None:
    """The machine's memory in bytes, or None where the platform does not say."""
    try:
        size = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None
    return size if size > 0 else None


def n_parameters(n_mfs: Sequence[int], d: int, m: int) -> int:
    """Parameters of a CANFIS of ``n_mfs`` MFs per term on ``d`` terms and ``m`` outputs: a
    centre and a width per MF, ``d + 1`` consequents per rule and output."""
    return math.prod(int(v) for v in n_mfs) * (d + 1) * m + 2 * sum(int(v) for v in n_mfs)


def check_size(n_mfs: Sequence[int], d: int, m: int, n: int, *,
               min_norm: bool = False) -> None:
    """Refuse, before allocating anything, a model too large to train.

    ``min_norm``: the closed-form fit of fewer samples than parameters
    (:class:`~.estimator.CanfisRegressor`), which holds the ``n x K`` design matrix a few
    times instead of the Levenberg-Marquardt fit's blocks and normal matrix.

    Raises
    ------
    DataError
        Naming ``n_mfs``, the number of rules and the memory the training would need.
    """
    rules = math.prod(int(v) for v in n_mfs)
    if rules > MAX_RULES:
        raise DataError(
            f"`n_mfs` {','.join(map(str, n_mfs))} gives {rules} rules (at most {MAX_RULES}); "
            "use fewer membership functions per term, 1 on most terms", argument="n_mfs"
        )
    k = rules * (d + 1)
    p = n_parameters(n_mfs, d, m)
    if min_norm:
        need = 8 * (4 * n * k + 2 * n * n)
    else:
        # One QR block of [M | Y], the Jacobian block, the LM normal matrix, the sensitivities.
        need = 8 * ((k + m) * min(n, CHUNK) * 3 + p * p * 4 + 2 * m * p * min(n, CHUNK))
    if need > MEMORY_BUDGET:
        raise DataError(
            f"`n_mfs` {','.join(map(str, n_mfs))} gives {rules} rules and {p} parameters; "
            f"training would need about {need / 1024**3:.1f} GiB (at most "
            f"{MEMORY_BUDGET / 1024**3:.0f} GiB); use fewer membership functions",
            argument="n_mfs"
        )
    ram = physical_memory()
    if not min_norm and ram is not None:
        total = need + n * sample_memory(p)
        if total > MEMORY_SHARE * ram:
            # Refused here, not by a MemoryError: with the kernel's overcommit the allocation
            # succeeds and the machine swaps or the process is killed.
            raise DataError(
                f"{n:,} training samples with {p} parameters: training would need about "
                f"{total / 1024**3:.0f} GiB, more than {100 * MEMORY_SHARE:.0f} % of this "
                f"machine's {ram / 1024**3:.0f} GiB; train on fewer or shorter records (or a "
                "lower --resample rate)"
            )
