"""What a closed-loop scenario is: reference profiles, options and pass/fail limits.

:class:`Scenario` is the parsed form of a scenario file (read by
:func:`~.scenarios.load_scenario`); its reference is one of :data:`REFERENCE_KINDS`.  The
``pedal`` kind maps pedal travel to a pressure demand through the reference plant's pedal
simulator and brake characteristic (:mod:`ebs_surrogate.plant.pedal`), so the scenario and the
plant share one truth.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ScenarioError
from ..plant.params import PlantParams
from ..plant.pedal import BrakeCharacteristic, mc_pressure_nominal_bar
from ..runtime.document import SAMPLE_TIME_RANGE

__all__ = [
    "Scenario",
    "Limit",
    "SampledReference",
    "REFERENCE_KINDS",
    "mc_pressure",
    "brake_demand",
    "MAX_SAMPLES",
    "MIN_SAMPLE_TIME",
    "check_sample_time",
    "TOLERANCE",
    "whole_samples",
]

#: Absolute slack of every comparison with a bound (scenario limits and baselines): metrics
#: computed on the sample grid are sums of float steps, e.g. a rise time of
#: 0.12000000000000001 s must meet a limit of 0.12 s.
TOLERANCE = 1e-12

#: Most controller samples a run may have (10 million: about 3 h at 1 ms; each sample keeps
#: a few floats, so more would not fit in memory on a small machine).
MAX_SAMPLES = 10_000_000

#: Shortest sample time (s) of a scenario or a controller: the shortest a model file may have
#: (:data:`ebs_surrogate.runtime.document.SAMPLE_TIME_RANGE`).  Far shorter ones (5e-324 s, a
#: subnormal) leave nothing to discretise a controller with.
MIN_SAMPLE_TIME = SAMPLE_TIME_RANGE[0]


def check_sample_time(sample_time: float, what: str) -> None:
    """Refuse a sample time below :data:`MIN_SAMPLE_TIME`; ``what`` names it in the message
    (``"x.toml: `sample_time`"``)."""
    if not sample_time >= MIN_SAMPLE_TIME:
        raise ScenarioError(f"{what} ({sample_time:g} s) is below {MIN_SAMPLE_TIME:g} s, the "
                            "shortest sample time ebs-surrogate runs")


def whole_samples(duration: float, sample_time: float) -> bool:
    """Whether ``duration`` is a whole number of ``sample_time`` (up to the division's
    rounding, which grows with the number of samples)."""
    n = duration / sample_time
    return abs(n - round(n)) <= 1e-6 + 1e-9 * n


#: Required keys of each reference kind (all numbers).
REFERENCE_KINDS: dict[str, tuple[str, ...]] = {
    "step": ("initial", "final", "t_step"),
    "ramp": ("initial", "final", "rate", "t_start"),
    "triangle": ("low", "high", "frequency", "t_start"),
    "sine_sweep": ("mean", "amplitude", "f_start", "f_end", "t_start"),
    "pedal": ("travel", "t_start", "ramp_time"),
    "table": ("time", "value"),
    "csv": ("file",),
}


@dataclass(frozen=True)
class Limit:
    """Pass/fail band of one metric: ``min <= value <= max`` (either side may be absent)."""

    metric: str
    min: float | None = None
    max: float | None = None

    def check(self, value: float) -> bool:
        """True if ``value`` lies in the band, give or take :data:`TOLERANCE` (``nan`` never)."""
        if math.isnan(value):
            return False
        if self.min is not None and value < self.min - TOLERANCE:
            return False
        return not (self.max is not None and value > self.max + TOLERANCE)


@dataclass(frozen=True)
class SampledReference:
    """A demand given as samples (kinds ``table`` and ``csv``).

    Attributes
    ----------
    time, value : ndarray of shape (n,)
        Time stamps (s, strictly increasing) and demand (bar).
    interpolation : {"linear", "hold"}
        Between samples: straight line, or the previous value held.
    """

    time: np.ndarray
    value: np.ndarray
    interpolation: str = "linear"

    def at(self, t: np.ndarray) -> np.ndarray:
        """Demand at times ``t`` (first value before, last value after the samples)."""
        if self.interpolation == "hold":
            idx = np.searchsorted(self.time, t + 1e-12, side="right") - 1
            return self.value[np.clip(idx, 0, self.value.size - 1)]
        return np.interp(t, self.time, self.value)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: reference profile, run options and limits.

    Attributes
    ----------
    name : str
        File stem.
    description : str
        One line.
    duration, sample_time : float
        Run length and controller sample time (s).
    kind : str
        Reference kind (key of :data:`REFERENCE_KINDS`).
    reference : dict of str to float
        The kind's parameters.
    noise_rms : float
        Measurement noise (bar rms).
    delay_samples : int
        Extra measurement delay (samples).
    eval_start : float
        Start of the tracking-metric window (s).
    limits : tuple of Limit
        Pass/fail limits.
    source : Path or None
        File the scenario came from.
    samples : SampledReference or None
        The demand samples of a ``table`` or ``csv`` scenario (``reference`` is then empty).
    """

    name: str
    description: str
    duration: float
    sample_time: float
    kind: str
    reference: Mapping[str, float]
    noise_rms: float = 0.0
    delay_samples: int = 0
    eval_start: float = 0.0
    limits: tuple[Limit, ...] = ()
    source: Path | None = field(default=None, compare=False)
    samples: SampledReference | None = field(default=None, compare=False)

    @property
    def n_samples(self) -> int:
        """Number of controller samples."""
        return int(round(self.duration / self.sample_time))

    def check_length(self) -> None:
        """Refuse a run of more than :data:`MAX_SAMPLES` samples, with fewer than 2 samples to
        score or not longer than its delay.

        Checked when the scenario is read and again at the controller's sample time, before
        anything runs.

        Raises
        ------
        ScenarioError
            Naming the scenario file and the key ``duration``, ``options.eval_start`` (fewer
            than 2 samples at or after it) or ``options.delay_samples``.
        """
        where = str(self.source) if self.source is not None else f"scenario `{self.name}`"
        ratio = self.duration / self.sample_time
        if not ratio <= MAX_SAMPLES:
            raise ScenarioError(
                f"{where}: `duration` {self.duration:g} s is {ratio:.3g} samples of "
                f"{self.sample_time:g} s; at most {MAX_SAMPLES:,} are allowed"
            )
        scored = self.scored_samples()
        if scored < 2:  # no metric at all: every limit null, and fidelity would compare nothing
            raise ScenarioError(
                f"{where}: `options.eval_start` ({self.eval_start:g} s) leaves {scored} "
                f"sample(s) of {self.sample_time:g} s to score; the metrics need at least 2"
            )
        if self.delay_samples >= self.n_samples:
            delay = (str(self.delay_samples) if self.delay_samples < 10**15
                     else f"an integer of {len(str(self.delay_samples))} digits")
            raise ScenarioError(
                f"{where}: `options.delay_samples` ({delay}) must be less than the "
                f"{self.n_samples} samples of the run ({self.sample_time:g} s each): the "
                "controller would never see the plant"
            )

    def scored_samples(self) -> int:
        """How many of the run's samples lie at or after ``eval_start`` (what the metrics see;
        counted without making :meth:`time`)."""
        n, dt, start = self.n_samples, self.sample_time, self.eval_start - 1e-12
        k = max(0, min(n, math.ceil(start / dt)))  # then exactly as k * dt >= start decides
        while k > 0 and (k - 1) * dt >= start:
            k -= 1
        while k < n and k * dt < start:
            k += 1
        return n - k

    def time(self) -> np.ndarray:
        """Sample times ``k dt``, shape (n_samples,), in s."""
        return np.arange(self.n_samples) * self.sample_time

    @property
    def step(self) -> tuple[float, float, float] | None:
        """``(t_step, initial, final)`` for a step scenario, else None."""
        if self.kind != "step":
            return None
        ref = self.reference
        return ref["t_step"], ref["initial"], ref["final"]

    def reference_signal(self, time: Any = None) -> np.ndarray:
        """Pressure demand (bar) at ``time`` (s; default :meth:`time`)."""
        t = self.time() if time is None else np.asarray(time, dtype=float)
        if self.samples is not None:
            return self.samples.at(t)
        return _profile(self.kind, self.reference, t)


def mc_pressure(travel_mm: Any, params: PlantParams | None = None) -> np.ndarray:
    """Pedal-simulator pressure (bar) for pedal travel (mm), without hysteresis.

    The reference plant's pedal simulator on its mean branch
    (:func:`ebs_surrogate.plant.pedal.mc_pressure_nominal_bar`), element-wise.
    """
    p = params if params is not None else PlantParams()
    s = np.asarray(travel_mm, dtype=float)
    return np.vectorize(lambda v: mc_pressure_nominal_bar(p, v), otypes=[float])(s)


def brake_demand(travel_mm: Any, mc_bar: Any, params: PlantParams | None = None) -> np.ndarray:
    """Pressure demand (bar) of the ``pedal`` scenarios: the plant's brake characteristic.

    :meth:`ebs_surrogate.plant.pedal.BrakeCharacteristic.raw`, element-wise: travel dominates
    at low demand, pedal-simulator pressure at high demand, 180 bar at full travel. No rate
    limit: the ``pedal`` scenarios model emergency applications, which bypass it.
    """
    raw = BrakeCharacteristic(params if params is not None else PlantParams()).raw
    return np.vectorize(raw, otypes=[float])(
        np.asarray(travel_mm, dtype=float), np.asarray(mc_bar, dtype=float)
    )


def _profile(kind: str, ref: Mapping[str, float], t: np.ndarray) -> np.ndarray:
    if kind == "step":
        return np.where(t >= ref["t_step"] - 1e-12, ref["final"], ref["initial"])
    if kind == "ramp":
        sign = 1.0 if ref["final"] >= ref["initial"] else -1.0
        r = ref["initial"] + sign * ref["rate"] * np.maximum(t - ref["t_start"], 0.0)
        lo, hi = sorted((ref["initial"], ref["final"]))
        return np.clip(r, lo, hi)
    if kind == "triangle":
        phase = np.maximum(t - ref["t_start"], 0.0) * ref["frequency"] % 1.0
        tri = 1.0 - np.abs(2.0 * phase - 1.0)
        return ref["low"] + (ref["high"] - ref["low"]) * tri
    if kind == "sine_sweep":
        t_end = t[-1] if t.size else ref["t_start"]
        span = max(t_end - ref["t_start"], 1e-9)
        tau = np.maximum(t - ref["t_start"], 0.0)
        f0, f1 = ref["f_start"], ref["f_end"]
        k = math.log(f1 / f0) / span
        phase = 2 * math.pi * f0 * (np.expm1(k * tau) / k if k != 0 else tau)
        return ref["mean"] + ref["amplitude"] * np.sin(phase)
    if kind == "pedal":
        frac = np.clip((t - ref["t_start"]) / ref["ramp_time"], 0.0, 1.0)
        travel = ref["travel"] * frac
        return brake_demand(travel, mc_pressure(travel))
    raise ScenarioError(f"unknown reference kind `{kind}`")  # pragma: no cover
