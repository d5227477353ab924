"""Uniform time bases: the sample step of a time column, uniform grids, rate checks.

Pure functions on arrays (no :class:`~ebs_surrogate.data.container.Dataset` here); the
container and the readers build on them.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import DataError

__all__ = ["check_rate", "rounded_step", "uniform_grid", "time_unit_hint", "step_slack",
           "bridged_gaps", "MAX_GRID_SAMPLES", "GAP_FACTOR"]


def check_rate(rate: object, argument: str) -> float:
    """Return ``rate`` as a positive finite float of Hz, else raise naming ``argument``."""
    if isinstance(rate, bool) or not isinstance(rate, int | float | np.floating | np.integer):
        raise DataError(f"`{argument}` must be a positive number of Hz, got {rate!r}",
                        argument=argument)
    value = float(rate)
    if not (math.isfinite(value) and value > 0):
        raise DataError(f"`{argument}` must be a positive number of Hz, got {rate!r}",
                        argument=argument)
    return value


def step_slack(time: np.ndarray) -> float:
    """How far a step between two time stamps, and their median step, may be off by the
    stamps' representation alone: two spacings of a double at the largest stamp.

    A stamp read into a double is off by up to half a spacing (2.4e-7 s at an epoch time of
    1.7e9 s, a quarter of a step at 1 MHz): a step of perfectly uniform stamps is off by up to
    one spacing, and so is their median.
    """
    return 2.0 * float(np.spacing(np.max(np.abs(time)))) if time.size else 0.0


def rounded_step(time: np.ndarray) -> float:
    """Median step of a time column, rounded to the resolution of its time stamps.

    The resolution is the coarsest decimal grid ``10**-d`` (``d <= 12``) that holds every time
    stamp to rounding; the median step is rounded to ``d`` decimals.  Time stamps on no such
    grid give the median rounded to 12 significant digits.  Either way, a whole number of hertz
    ``N`` (nearest the inverse of that step or of the mean step) is taken instead when every
    stamp is ``t[0] + k / N`` to its rounding (decimals, or significant digits as in
    ``%.10g``): 30 Hz stamped to 6 decimals (steps of 0.033333 s) or at full precision is
    ``1 / 30``, not ``0.033333`` or ``0.0333333333333``, and 750 Hz stamped as ``%.10g`` is
    ``1 / 750`` whatever the record's length.

    Jittered stamps (a logger's clock: ``t[0] + k T`` plus noise beyond their rounding, on no
    step's grid) give the least-squares step of the stamps over ``k`` instead of the median
    step, which is one noisy step: the fewest significant digits, or the whole number of hertz,
    within three standard errors of it (see :func:`_jittered_step`).  So two records of one
    logger, or a record and the model trained on another, agree: 1 kHz stamped to 9 decimals
    with 0.2 % jitter is ``0.001``, where the median step was ``0.000999991`` on one record and
    ``0.001`` on the next.

    Parameters
    ----------
    time : ndarray of shape (n,), n >= 2

    Returns
    -------
    float
    """
    median = float(np.median(np.diff(time)))
    scale = float(np.max(np.abs(time))) or 1.0
    for d in range(13):
        grid = time * 10.0**d
        slack = 8 * np.finfo(float).eps * scale * 10.0**d + 1e-9
        if float(np.max(np.abs(grid - np.rint(grid)))) <= slack:
            step = round(median, d)
            if step > 0:
                held = _whole_hertz(time, step, 10.0**-d, slack * 10.0**-d)
                return held if held is not None else _jittered_step(time, step)
    step = float(f"{median:.12g}")
    held = _whole_hertz(time, step, 0.0, 8 * np.finfo(float).eps * scale)
    return held if held is not None else _jittered_step(time, step)


def _jittered_step(time: np.ndarray, fallback: float) -> float:
    """The step of stamps ``t[0] + k T`` plus jitter: the least-squares slope of the stamps
    over ``k``, as the number with the fewest significant digits (at most 12), or ``1 / N``
    for a whole number of hertz ``N`` (preferred at equal digits), within three standard errors
    of the slope and 1e-6 of it; the slope to 12 digits when none is.  ``fallback`` (the
    rounded median step) when the slope is not positive."""
    n = time.shape[0]
    k = np.arange(n, dtype=float) - 0.5 * (n - 1)
    t = time - time[0]
    t = t - float(np.mean(t))
    kk = float(k @ k)
    slope = float(k @ t) / kk
    if not (np.isfinite(slope) and slope > 0):
        return fallback
    resid = t - slope * k
    se = math.sqrt(float(resid @ resid) / max(n - 2, 1) / kk)
    tol = min(3.0 * se, 1e-6 * slope) + 4 * np.finfo(float).eps * slope
    hz = round(1.0 / slope)
    hz_digits = len(str(hz).rstrip("0")) if hz >= 1 else 99
    for digits in range(1, 13):
        if hz_digits <= digits and abs(1.0 / hz - slope) <= tol:
            return 1.0 / hz
        candidate = float(f"{slope:.{digits - 1}e}")
        if abs(candidate - slope) <= tol:
            return candidate
    return float(f"{slope:.12g}")


def _significant_rounding(time: np.ndarray) -> np.ndarray:
    """Per time stamp, one unit in the last of the fewest significant digits (at most 16)
    that hold every stamp -- the rounding of stamps written as ``%.10g`` (0 where none do).

    Stamps written with a fixed number of significant digits have more decimals near 0 than
    later on, so no one decimal grid describes their rounding.
    """
    t = np.abs(time)
    nz = t > 0
    if not nz.any():
        return np.zeros_like(t)
    exp = np.zeros_like(t)
    exp[nz] = np.floor(np.log10(t[nz]))
    tiny = 4 * np.finfo(float).eps * t
    for digits in range(1, 17):
        unit = 10.0 ** (exp - digits + 1)
        if np.all(np.abs(np.rint(t / unit) * unit - t)[nz] <= tiny[nz]):
            return np.where(nz, unit, 0.0)
    return np.zeros_like(t)


def _whole_hertz(time: np.ndarray, step: float, stamp: float, slack: float) -> float | None:
    """``step``, unless it does not hold the time stamps (``time[0] + k step`` off by more than
    ``slack``) and ``1 / N``, a whole number of hertz, does (each stamp off by at most its
    rounding -- the decimal ``stamp`` or its significant digits, whichever is coarser -- and
    that of the first stamp, plus ``slack``); None when neither holds them (jittered stamps)."""
    k = np.arange(time.shape[0], dtype=float)
    if float(np.max(np.abs(time - (time[0] + k * step)))) <= slack:
        return step
    rounding = np.maximum(stamp, _significant_rounding(time))  # only needed here
    span = float(time[-1] - time[0])
    # The median step of coarse stamps can be a rounded one (0.00133 for 750 Hz at 7 digits
    # beyond 10 s); the mean step over the record is not.
    for hz in dict.fromkeys((round(1.0 / step), round((k[-1] / span) if span > 0 else 0.0))):
        off = np.abs(time - (time[0] + k / hz)) - rounding - rounding[0] if hz >= 1 else None
        if off is not None and float(np.max(off)) <= slack:
            return 1.0 / hz
    return None


def time_unit_hint(sample_time: float, expected: float) -> str:
    """A clause for a message saying that ``sample_time`` differs from ``expected``: when it is
    ``10**3``, ``10**6`` or ``10**9`` times ``expected`` (to 1e-6), the time column is probably
    in ms, us or ns, which resampling would stretch, not fix; else ``""``.

    Examples
    --------
    >>> time_unit_hint(1.0, 0.001)[:35]
    '; is its time column in ms? it must'
    """
    for k, unit in ((3, "ms"), (6, "us"), (9, "ns")):
        if abs(sample_time / expected / 10.0**k - 1.0) <= 1e-6:
            return (f"; is its time column in {unit}? it must be in s (or declare "
                    f'`"time": {{"unit": "{unit}"}}` in its manifest.json)')
    return ""


#: A step between two time stamps longer than this many times their median step (and than
#: this many steps of the new grid) is a gap: resampling bridges it by a straight line.
GAP_FACTOR = 2.0


def bridged_gaps(time: np.ndarray, rate: float) -> str | None:
    """What linear interpolation onto a ``rate`` Hz grid makes of the gaps in ``time``.

    A gap is a step longer than :data:`GAP_FACTOR` times the median step and than
    :data:`GAP_FACTOR` steps of the grid (a slower channel up-sampled has none): a dropped
    stretch of a CSV log, or samples an MDF file marks invalid, which its reader leaves out.

    Parameters
    ----------
    time : ndarray of shape (n,)
        Strictly increasing time stamps (s).
    rate : float
        The grid's rate (Hz).

    Returns
    -------
    str or None
        One sentence (how many gaps, the longest, where), or None without a gap.
    """
    steps = np.diff(np.asarray(time, dtype=float))
    if steps.size == 0:
        return None
    median = float(np.median(steps))
    gaps = np.flatnonzero(steps > GAP_FACTOR * max(median, 1.0 / rate))
    if not gaps.size:
        return None
    k = int(gaps[np.argmax(steps[gaps])])
    ratio = steps[k] / median
    times = f"{ratio:.0f}" if ratio >= 10 else f"{ratio:.2g}"
    return (f"resampling to {rate:g} Hz bridged {gaps.size} gap(s) in the time stamps by a "
            f"straight line (the longest {steps[k]:.6g} s from t = {time[k]:.6g} s, "
            f"{times} times the median step): there the data were not measured")


#: Most samples a resampled record may have (800 MB per signal): a rate far above the data's
#: (``--resample 1e9`` on seconds of data) is refused instead of running out of memory.
MAX_GRID_SAMPLES = 100_000_000


def uniform_grid(start: float, stop: float, rate: float, *, where: str = "data") -> np.ndarray:
    """Return ``start + k / rate`` for every ``k >= 0`` with the time not after ``stop``.

    Parameters
    ----------
    start, stop : float
        First and last admissible time, in seconds.
    rate : float
        Sample rate in Hz.
    where : str
        The data named in messages (a file name).

    Returns
    -------
    ndarray of shape (n,)
        The grid in seconds (a point within 1e-6 samples of ``stop`` counts as inside).

    Raises
    ------
    DataError
        Naming ``rate`` if the grid would have more than :data:`MAX_GRID_SAMPLES` samples.
    """
    span = (stop - start) * rate
    if span >= MAX_GRID_SAMPLES:
        raise DataError(f"{where}: `rate` {rate:g} Hz over {stop - start:.6g} s gives "
                        f"{span:.3g} samples, more than {MAX_GRID_SAMPLES:.0e}; resample to a "
                        "lower rate", argument="rate")
    n = int(math.floor(span + 1e-6)) + 1
    return start + np.arange(max(n, 0)) / rate
