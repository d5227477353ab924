"""Small surrogate models with seeded random CANFIS parameters, for FMU tests (no training)."""

from __future__ import annotations

import math

import numpy as np

from ebs_surrogate.runtime import canfis, narx

TS = 1e-3
PAPER_IN = ("pedal_travel", "mc_pressure")
PAPER_OUT = ("actuator_volume", "actuator_pressure")
ACT_IN = ("plunger_cmd",)
ACT_OUT = ("actuator_pressure", "actuator_volume")
UNITS = {
    "pedal_travel": "mm", "mc_pressure": "bar", "plunger_cmd": "mm",
    "actuator_pressure": "bar", "actuator_volume": "cm3",
}


def zero_arx(lower: object, upper: object, n_outputs: int) -> canfis.CanfisParams:
    """A one-rule ARX baseline with zero consequents (a model file needs an ARX): while a
    state term is outside its training range, the guard feeds back zeros."""
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    d = lo.size
    return canfis.CanfisParams(
        (1,) * d, tuple(np.array([0.5 * (a + b)]) for a, b in zip(lo, hi, strict=True)),
        tuple(np.array([math.log(b - a)]) for a, b in zip(lo, hi, strict=True)),
        np.zeros((1, d + 1, n_outputs)))


#: Output range of the random models: wide enough that the output guard never acts.
WIDE = 1e3


def random_model(
    name: str, n_mfs: tuple[int, ...], inputs: tuple[str, ...], outputs: tuple[str, ...],
    terms: list[tuple[str, int]], seed: int, lo: list[float], hi: list[float],
) -> narx.NarxModel:
    rng = np.random.default_rng(seed)
    d, m, r = len(n_mfs), len(outputs), math.prod(n_mfs)
    lo_a, hi_a = np.asarray(lo), np.asarray(hi)
    params = canfis.CanfisParams(
        n_mfs,
        tuple(np.sort(rng.uniform(lo_a[i], hi_a[i], n)) for i, n in enumerate(n_mfs)),
        tuple(np.log(np.full(n, 0.4 * (hi_a[i] - lo_a[i]))) for i, n in enumerate(n_mfs)),
        rng.normal(size=(r, d + 1, m)) * 0.1,
    )
    st = narx.NarxStructure(inputs, outputs, tuple(narx.Term(s, lag) for s, lag in terms))
    return narx.NarxModel(
        name, st, params, TS, lo_a, hi_a, rng.uniform(0.1, 0.5, m), units=dict(UNITS),
        output_lower=np.full(m, -WIDE), output_upper=np.full(m, WIDE),
        arx=zero_arx(lo_a, hi_a, m),
    )


def paper_model() -> narx.NarxModel:
    return random_model(
        "paper n=4", (4, 4), PAPER_IN, PAPER_OUT, [("pedal_travel", 1), ("mc_pressure", 1)],
        seed=1, lo=[0.0, 0.0], hi=[10.0, 5.0],
    )


def large_model() -> narx.NarxModel:
    """The actuator's signals with 32 rules: 384 consequent coefficients, above
    ``canfis.STRAIGHT_LINE_LIMIT``, so the free run evaluates it through numpy."""
    return random_model(
        "large", (4, 4, 2, 1, 1), ACT_IN, ACT_OUT,
        [("plunger_cmd", 1), ("plunger_cmd", 2), ("actuator_pressure", 1),
         ("actuator_pressure", 2), ("actuator_volume", 1)],
        seed=3, lo=[0.0, 0.0, -2.0, -2.0, -2.0], hi=[10.0, 10.0, 2.0, 2.0, 2.0],
    )


def actuator_model() -> narx.NarxModel:
    # A contracting map (small consequents) keeps the free run bounded.
    return random_model(
        "actuator", (1, 3, 1, 1, 1), ACT_IN, ACT_OUT,
        [("plunger_cmd", 1), ("plunger_cmd", 2), ("actuator_pressure", 1),
         ("actuator_pressure", 2), ("actuator_volume", 1)],
        seed=2, lo=[0.0, 0.0, -2.0, -2.0, -2.0], hi=[10.0, 10.0, 2.0, 2.0, 2.0],
    )


GAIN = 2.63  # mm of plunger per cm3 of volume
ALPHA = 0.05  # volume lag per 1 ms sample
STIFF = 30.0  # bar per cm3


def servo_plant_model(offset: float, *, p_upper: float = 225.0) -> narx.NarxModel:
    """One rule: V(k) = V(k-1) + ALPHA (cmd(k-1) / GAIN - V(k-1)), p(k) = STIFF V(k-1) + offset."""
    st = narx.NarxStructure(ACT_IN, ACT_OUT,
                            (narx.Term("plunger_cmd", 1), narx.Term("actuator_volume", 1)))
    cons = np.array([[[0.0, ALPHA / GAIN], [STIFF, 1.0 - ALPHA], [offset, 0.0]]])
    params = canfis.CanfisParams((1, 1), (np.zeros(1), np.zeros(1)),
                                 (np.log([40.0]), np.log([15.0])), cons)
    return narx.NarxModel("plant", st, params, TS, np.array([-40.0, -1.0]),
                          np.array([40.0, 15.0]), np.array([offset, 0.0]),
                          output_lower=np.array([min(offset, 0.0), 0.0]),
                          output_upper=np.array([p_upper, 15.0]))
