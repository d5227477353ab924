"""Identification experiments: random pressure-demand profiles over the whole operating envelope.

The demand drives the production boost controller in closed loop with the actuator
(:func:`~ebs_surrogate.plant.generate.simulate_pressure_demand`), so the plunger command the
surrogate learns from is the one a pressure controller produces.  A profile is a chain of
segments, each starting at the level the previous one ended at:

* ``step``: hold the present level, then step to a random level in 0-200 bar (a release when
  the new level is lower, a full release to 0 in a quarter of the draws);
* ``fast_apply``: release to 0, rest until the plunger is back at the port, then a step apply
  ending at 20-80 bar (the short, fast applies where the chamber overshoots);
* ``ramp``: ramp to a random level at a log-uniform rate of 100-3000 bar/s (up or down);
* ``multisine``: 4-6 sines with log-spaced frequencies in 0.5-20 Hz and random phases around
  a random mean (amplitude 3-40 bar, clipped into 0-200 bar);
* ``chirp``: logarithmic sine sweep 0.5 -> 20 Hz around a random mean;
* ``abs``: ABS-like modulation at a random level (30-180 bar): dumps to 20-60 % of the level
  and re-applies, 3-10 cycles per second.

The chained profile is then shaped like the module's own demand path: rate limited to
:data:`DEMAND_RATE_LIMIT_BAR_S` (the top ramp rate; the module's brake characteristic limits its
demand to 2500 bar/s and the closed-loop harness's controller to 3000 bar/s) and averaged over
10 ms, so a "step" is a 3000 bar/s transition and the plunger command does not jump by more than
the production module can make it (unshaped steps gave 20 mm command jumps in one sample, a
regime no controller in the loop produces).

:func:`top_holds` is a profile of its own for the top of the range: long holds at levels up to
:data:`TOP_MARGIN_BAR` above :data:`MAX_DEMAND_BAR`, so that data holding a demand at the top
of the operating range do not end just below it (a uniform level in 0-200 bar rarely lands
near 200, and a segment holds it for at most 0.6 s).

All levels, times and rates come from the ``numpy.random.Generator`` passed in; the same
generator state gives the same profile.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from ..errors import DataError
from ..units import SAMPLE_TIME

__all__ = ["ident_demand", "top_holds", "SEGMENT_KINDS", "MAX_DEMAND_BAR", "TOP_MARGIN_BAR",
           "DEMAND_RATE_LIMIT_BAR_S"]

#: Upper end of the demand range excited by the identification experiment (bar).
MAX_DEMAND_BAR = 200.0
#: How far above and below :data:`MAX_DEMAND_BAR` the levels of :func:`top_holds` lie (bar).
TOP_MARGIN_BAR = 15.0
#: Rate limit of the shaped demand (bar/s), both directions.
DEMAND_RATE_LIMIT_BAR_S = 3000.0

Segment = Callable[[np.random.Generator, float, float], np.ndarray]


def _hold(level: float, seconds: float, dt: float) -> np.ndarray:
    return np.full(max(1, int(round(seconds / dt))), level)


def _seg_step(rng: np.random.Generator, level: float, dt: float) -> np.ndarray:
    target = 0.0 if rng.random() < 0.25 else rng.uniform(0.0, MAX_DEMAND_BAR)
    return np.concatenate(
        [_hold(level, rng.uniform(0.1, 0.4), dt), _hold(target, rng.uniform(0.25, 0.6), dt)]
    )


def _seg_fast_apply(rng: np.random.Generator, level: float, dt: float) -> np.ndarray:
    return np.concatenate(
        [
            _hold(level, rng.uniform(0.05, 0.2), dt),
            _hold(0.0, rng.uniform(0.25, 0.6), dt),
            _hold(rng.uniform(20.0, 80.0), rng.uniform(0.25, 0.5), dt),
        ]
    )


def _seg_ramp(rng: np.random.Generator, level: float, dt: float) -> np.ndarray:
    target = rng.uniform(0.0, MAX_DEMAND_BAR)
    while abs(target - level) < 10.0:
        target = rng.uniform(0.0, MAX_DEMAND_BAR)
    rate = float(np.exp(rng.uniform(np.log(100.0), np.log(3000.0))))
    n = max(2, int(np.ceil(abs(target - level) / rate / dt)))
    ramp = np.linspace(level, target, n + 1)[1:]
    return np.concatenate([_hold(level, rng.uniform(0.05, 0.2), dt), ramp,
                           _hold(target, rng.uniform(0.1, 0.4), dt)])


def _oscillation_mean(rng: np.random.Generator) -> tuple[float, float]:
    mean = rng.uniform(15.0, 160.0)
    amp = rng.uniform(3.0, max(3.5, min(40.0, mean - 2.0, MAX_DEMAND_BAR - mean)))
    return mean, amp


def _approach(level: float, mean: float, rng: np.random.Generator, dt: float) -> np.ndarray:
    return np.concatenate([_hold(level, rng.uniform(0.05, 0.15), dt),
                           _hold(mean, rng.uniform(0.2, 0.4), dt)])


def _seg_multisine(rng: np.random.Generator, level: float, dt: float) -> np.ndarray:
    mean, amp = _oscillation_mean(rng)
    n_sines = int(rng.integers(4, 7))
    freqs = np.exp(np.linspace(np.log(0.5), np.log(20.0), n_sines)
                   + rng.uniform(-0.2, 0.2, n_sines))
    phases = rng.uniform(0.0, 2.0 * np.pi, n_sines)
    t = np.arange(int(round(rng.uniform(1.0, 2.5) / dt))) * dt
    wave = np.sum(np.sin(2.0 * np.pi * freqs[:, None] * t[None, :] + phases[:, None]), axis=0)
    wave *= amp / max(float(np.max(np.abs(wave))), 1e-9)
    wave -= wave[0]  # start at the mean without a jump
    body = np.clip(mean + wave, 0.0, MAX_DEMAND_BAR)
    return np.concatenate([_approach(level, mean, rng, dt), body])


def _seg_chirp(rng: np.random.Generator, level: float, dt: float) -> np.ndarray:
    mean, amp = _oscillation_mean(rng)
    span = rng.uniform(1.5, 3.0)
    f0, f1 = 0.5, 20.0
    t = np.arange(int(round(span / dt))) * dt
    k = np.log(f1 / f0) / span
    body = np.clip(mean + amp * np.sin(2.0 * np.pi * f0 * np.expm1(k * t) / k), 0.0,
                   MAX_DEMAND_BAR)
    return np.concatenate([_approach(level, mean, rng, dt), body])


def _seg_abs(rng: np.random.Generator, level: float, dt: float) -> np.ndarray:
    high = rng.uniform(30.0, 180.0)
    parts = [_approach(level, high, rng, dt)]
    for _ in range(int(rng.integers(3, 9))):
        period = 1.0 / rng.uniform(3.0, 10.0)
        duty = rng.uniform(0.3, 0.7)
        low = high * rng.uniform(0.2, 0.6)
        parts += [_hold(low, period * duty, dt), _hold(high, period * (1.0 - duty), dt)]
    return np.concatenate(parts)


_SEGMENTS: dict[str, tuple[Segment, float]] = {
    "step": (_seg_step, 0.30),
    "fast_apply": (_seg_fast_apply, 0.16),
    "ramp": (_seg_ramp, 0.20),
    "multisine": (_seg_multisine, 0.10),
    "chirp": (_seg_chirp, 0.08),
    "abs": (_seg_abs, 0.16),
}
#: Segment kinds of :func:`ident_demand`, in drawing order.
SEGMENT_KINDS: tuple[str, ...] = tuple(_SEGMENTS)


def _check_draw(rng: np.random.Generator, sample_time: float) -> None:
    """Refuse a sample time outside (0, 10 ms] or an ``rng`` that is not a Generator."""
    if not (np.isfinite(sample_time) and 0.0 < sample_time <= 0.01):
        raise DataError(f"`sample_time` must be in (0, 0.01] s, got {sample_time!r}")
    if not isinstance(rng, np.random.Generator):
        raise DataError(f"`rng` must be a numpy.random.Generator, got {type(rng).__name__}")


def ident_demand(
    duration_s: float,
    rng: np.random.Generator,
    sample_time: float = SAMPLE_TIME,
    *,
    kinds: Sequence[str] | None = None,
) -> np.ndarray:
    """Draw a random pressure-demand profile that covers the operating envelope.

    Parameters
    ----------
    duration_s : float
        Length in s (at least 2 s); the profile has ``round(duration_s / sample_time) + 1``
        samples.
    rng : numpy.random.Generator
        Source of all randomness.
    sample_time : float
        Sample time in s.
    kinds : sequence of str, optional
        Segment kinds to draw from (default all of :data:`SEGMENT_KINDS`), with their relative
        weights among themselves.

    Returns
    -------
    ndarray of shape (n_samples,)
        Pressure demand in bar, in ``[0, MAX_DEMAND_BAR]``, changing by at most
        ``DEMAND_RATE_LIMIT_BAR_S * sample_time`` per sample; 0 for the first 0.2 s and the last
        0.3 s (the plant starts and ends at rest).
    """
    if not (np.isfinite(duration_s) and duration_s >= 2.0):
        raise DataError(f"`duration_s` must be at least 2 s, got {duration_s!r}")
    _check_draw(rng, sample_time)
    n = int(round(duration_s / sample_time)) + 1
    head = int(np.ceil(0.2 / sample_time))
    tail = int(np.ceil(0.3 / sample_time))
    chosen = SEGMENT_KINDS if kinds is None else tuple(kinds)
    if not chosen:
        raise DataError("`kinds` is empty")
    unknown = [k for k in chosen if k not in _SEGMENTS]
    if unknown:
        raise DataError(f"`kinds`: unknown segment kind {unknown[0]!r}; known: "
                        f"{', '.join(SEGMENT_KINDS)}")
    funcs, weights = zip(*(_SEGMENTS[k] for k in chosen), strict=True)
    prob = np.asarray(weights) / np.sum(weights)
    parts = [np.zeros(head)]
    filled, level = head, 0.0
    while filled < n:
        seg = funcs[int(rng.choice(len(funcs), p=prob))](rng, level, sample_time)
        parts.append(seg)
        filled += seg.size
        level = float(seg[-1])
    raw = np.concatenate(parts)[:n]
    raw[n - tail - int(np.ceil(0.1 / sample_time)):] = 0.0  # 0.1 s to ramp down and settle
    return np.clip(_shape(raw, sample_time), 0.0, MAX_DEMAND_BAR)


def _shape(raw: np.ndarray, dt: float) -> np.ndarray:
    """Rate limit to :data:`DEMAND_RATE_LIMIT_BAR_S`, then a 10 ms moving average."""
    step = DEMAND_RATE_LIMIT_BAR_S * dt
    out = np.empty_like(raw)
    y = float(raw[0])
    for k, target in enumerate(raw.tolist()):
        d = target - y
        y += step if d > step else (-step if d < -step else d)
        out[k] = y
    width = max(1, int(round(0.01 / dt)))
    if width == 1:
        return out
    padded = np.pad(out, (width - 1, 0), mode="edge")  # causal: no demand before its cause
    return np.convolve(padded, np.ones(width) / width, mode="valid")


def top_holds(
    n_holds: int, rng: np.random.Generator, sample_time: float = SAMPLE_TIME
) -> np.ndarray:
    """Draw long holds at the top of the operating range and just above it.

    Parameters
    ----------
    n_holds : int
        Number of holds (at least 1).
    rng : numpy.random.Generator
        Source of all randomness.
    sample_time : float
        Sample time in s.

    Returns
    -------
    ndarray
        Pressure demand in bar, shaped as :func:`ident_demand`'s: 0.2 s at rest, then for each
        hold a start level held 0.2-0.5 s (the level the last hold ended at for the even
        holds, a random level in 0-160 bar for the odd ones) and a step to a level in
        ``MAX_DEMAND_BAR`` +- :data:`TOP_MARGIN_BAR` held 1-2 s; then 0.5 s at rest.  The
        levels are stratified: one in each of ``n_holds`` equal parts of that band, in random
        order.  About ``0.7 + 1.85 n_holds`` s long.
    """
    if isinstance(n_holds, bool) or not isinstance(n_holds, int) or n_holds < 1:
        raise DataError(f"`n_holds` must be a positive integer, got {n_holds!r}")
    _check_draw(rng, sample_time)
    # Stratified levels: one in each of n_holds equal parts of the band, in random order, so
    # the highest hold is always within 2 * TOP_MARGIN_BAR / n_holds of the band's top.
    band = 2.0 * TOP_MARGIN_BAR / n_holds
    levels = (MAX_DEMAND_BAR - TOP_MARGIN_BAR
              + (rng.permutation(n_holds) + rng.uniform(size=n_holds)) * band)
    parts = [_hold(0.0, 0.2, sample_time)]
    level = 0.0
    for i in range(n_holds):
        start = level if i % 2 == 0 else rng.uniform(0.0, 160.0)
        level = float(levels[i])
        parts += [_hold(start, rng.uniform(0.2, 0.5), sample_time),
                  _hold(level, rng.uniform(1.0, 2.0), sample_time)]
    parts.append(_hold(0.0, 0.5, sample_time))
    return _shape(np.concatenate(parts), sample_time)
