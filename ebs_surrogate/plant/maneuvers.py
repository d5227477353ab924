"""Driver model: random pedal-travel profiles (normal stops, panic stops, modulated braking...).

Each profile is a sequence of braking events separated by rests; every event starts and ends
with the pedal at 0. An event is a list of ``(duration_s, travel_mm)`` knots reached by linear
ramps (a sinusoid is sampled as knots); the knots are interpolated at the sample times and
smoothed over 10 ms. All timing and depths come from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..errors import DataError
from ..units import SAMPLE_TIME

__all__ = ["pedal_profile", "MANEUVER_KINDS", "FULL_TRAVEL_MM"]

#: Deepest pedal travel used by the driver model (about 180 bar demand).
FULL_TRAVEL_MM = 80.0

Knots = list[tuple[float, float]]
Event = Callable[[np.random.Generator], Knots]


def _normal_stop(rng: np.random.Generator) -> Knots:
    depth = rng.uniform(12.0, 72.0)
    knots = [(depth / rng.uniform(60.0, 250.0), depth), (rng.uniform(0.4, 2.0), depth)]
    if rng.random() < 0.4:
        d2 = float(np.clip(depth * rng.uniform(0.7, 1.3), 8.0, 76.0))
        knots += [(rng.uniform(0.15, 0.6), d2), (rng.uniform(0.3, 1.2), d2)]
        depth = d2
    knots.append((depth / rng.uniform(80.0, 300.0), 0.0))
    return knots


def _panic_stop(rng: np.random.Generator, hard_release: bool) -> Knots:
    depth = rng.uniform(70.0, FULL_TRAVEL_MM)
    release = rng.uniform(0.04, 0.12) if hard_release else depth / rng.uniform(100.0, 300.0)
    return [(rng.uniform(0.08, 0.12), depth), (rng.uniform(0.4, 2.0), depth), (release, 0.0)]


def _hard_release(rng: np.random.Generator) -> Knots:
    depth = rng.uniform(30.0, 70.0)
    return [
        (depth / rng.uniform(80.0, 250.0), depth),
        (rng.uniform(0.3, 1.5), depth),
        (rng.uniform(0.04, 0.1), 0.0),
    ]


def _modulated(rng: np.random.Generator) -> Knots:
    base = rng.uniform(20.0, 55.0)
    amp = rng.uniform(4.0, min(20.0, base - 5.0))
    freq = rng.uniform(0.5, 3.0)
    dur = rng.uniform(1.5, 4.0)
    knots = [(base / rng.uniform(80.0, 250.0), base)]
    n = max(2, int(dur / 0.02))
    phase = np.sin(2.0 * np.pi * freq * 0.02 * np.arange(1, n + 1))
    knots += [(0.02, float(base + amp * ph)) for ph in phase]
    knots.append((base / rng.uniform(80.0, 250.0), 0.0))
    return knots


def _pumping(rng: np.random.Generator) -> Knots:
    knots: Knots = []
    for _ in range(int(rng.integers(3, 7))):
        depth = rng.uniform(20.0, 60.0)
        knots += [
            (rng.uniform(0.08, 0.25), depth),
            (rng.uniform(0.05, 0.3), depth),
            (rng.uniform(0.08, 0.2), rng.uniform(0.0, 8.0)),
            (rng.uniform(0.05, 0.25), 0.0),
        ]
    return knots


def _creep(rng: np.random.Generator) -> Knots:
    depth = rng.uniform(15.0, 60.0)
    return [
        (rng.uniform(2.0, 5.0), depth),
        (rng.uniform(0.5, 2.0), depth),
        (rng.uniform(1.0, 3.0), 0.0),
    ]


def _staircase(rng: np.random.Generator) -> Knots:
    knots: Knots = []
    level = 0.0
    for _ in range(int(rng.integers(2, 5))):
        level = float(np.clip(level + rng.uniform(12.0, 28.0), 0.0, FULL_TRAVEL_MM))
        knots += [(rng.uniform(0.1, 0.5), level), (rng.uniform(0.3, 1.0), level)]
    knots.append((level / rng.uniform(60.0, 250.0), 0.0))
    return knots


_MIXES: dict[str, tuple[tuple[Event, float], ...]] = {
    # The training mix must excite the actuator's saturations (speed limit on fast applies and
    # hard releases) often enough for a model to learn them, not only the normal stops.
    "mixed": (
        (_normal_stop, 0.22),
        (lambda g: _panic_stop(g, g.random() < 0.5), 0.2),
        (_hard_release, 0.14),
        (_modulated, 0.12),
        (_pumping, 0.1),
        (_creep, 0.08),
        (_staircase, 0.14),
    ),
    "normal": ((_normal_stop, 1.0),),
    "panic": ((lambda g: _panic_stop(g, True), 0.6), (_hard_release, 0.4)),
    "modulated": ((_modulated, 0.6), (_pumping, 0.4)),
}
#: Valid values of ``kind`` in :func:`pedal_profile`.
MANEUVER_KINDS: tuple[str, ...] = tuple(_MIXES)


def pedal_profile(
    kind: str, duration_s: float, rng: np.random.Generator, sample_time: float = SAMPLE_TIME
) -> np.ndarray:
    """Draw a random pedal-travel profile.

    Parameters
    ----------
    kind : {"mixed", "normal", "panic", "modulated"}
        Maneuver mix: training mix of everything; normal stops; panic stops (0 -> 70-80 mm
        in about 100 ms) and hard releases; modulated braking and pumping.
    duration_s : float
        Length in s (at least 1 s); the profile has ``round(duration_s / sample_time) + 1``
        samples.
    rng : numpy.random.Generator
        Source of all randomness.
    sample_time : float
        Sample time in s.

    Returns
    -------
    ndarray of shape (n_samples,)
        Pedal travel in mm, in ``[0, FULL_TRAVEL_MM]``; at rest for at least 0.2 s at the start
        and 0.3 s at the end.
    """
    if kind not in _MIXES:
        raise DataError(f"`kind` must be one of {', '.join(MANEUVER_KINDS)}; got {kind!r}")
    if not (np.isfinite(duration_s) and duration_s >= 1.0):
        raise DataError(f"`duration_s` must be at least 1 s, got {duration_s!r}")
    if not (np.isfinite(sample_time) and 0.0 < sample_time <= 0.05):
        raise DataError(f"`sample_time` must be in (0, 0.05] s, got {sample_time!r}")
    if not isinstance(rng, np.random.Generator):
        raise DataError(f"`rng` must be a numpy.random.Generator, got {type(rng).__name__}")
    events, weights = zip(*_MIXES[kind], strict=True)
    prob = np.asarray(weights) / np.sum(weights)
    t = rng.uniform(0.25, 0.6)
    times, values = [0.0, t], [0.0, 0.0]
    end_rest = 0.3
    misses = 0
    while misses < 8:
        knots = events[int(rng.choice(len(events), p=prob))](rng)
        length = sum(d for d, _ in knots)
        if t + length + end_rest > duration_s:
            misses += 1
            continue
        for d, v in knots:
            t += d
            times.append(t)
            values.append(v)
        t += rng.uniform(0.3, 1.5)
        times.append(min(t, duration_s))
        values.append(0.0)
    times.append(duration_s)
    values.append(0.0)
    n = int(round(duration_s / sample_time)) + 1
    grid = np.arange(n) * sample_time
    prof = np.interp(grid, np.asarray(times), np.asarray(values))
    width = max(1, int(round(0.01 / sample_time)))
    if width > 1:
        kernel = np.ones(width) / width
        prof = np.convolve(np.pad(prof, (width // 2, width - 1 - width // 2), mode="edge"),
                           kernel, mode="valid")
    prof = np.clip(prof, 0.0, FULL_TRAVEL_MM)
    rest = int(np.ceil(0.2 / sample_time))
    prof[:rest] = 0.0
    prof[-int(np.ceil(end_rest / sample_time)):] = 0.0
    return prof
