"""Simulated nonlinear benchmark systems: deterministic train / validation / test records.

Each system mimics the structure, sample time and signal levels of a public nonlinear
system-identification benchmark (https://www.nonlinearbenchmark.org) without its data:

``cascaded_tanks``
    Two tanks in cascade (Schoukens & Noel, "Cascaded Tanks"): pump voltage -> lower tank level,
    square-root (Torricelli) outflows, the upper tank overflows at the top and part of the
    overflow falls into the lower tank.  T = 4 s, 1024 samples per record, levels 0-10 V.
``silverbox``
    A Duffing oscillator like the Silverbox electronic circuit: ``y'' + 2 z w y' + w^2 (y + a
    y^3) = b u``, random-phase multisine input, output position.  T = 1/610.35 s.
``wiener_hammerstein``
    Linear (1st-order low-pass) - static saturating diode-like nonlinearity - linear (2nd-order
    resonant), filtered-noise input, like the Wiener-Hammerstein benchmark.  T = 1/51 200 s.
``friction_drive``
    A DC drive (voltage -> speed) with viscous and Coulomb friction and stiction (Karnopp
    stick-slip model), random-level input crossing zero.  T = 10 ms.
``coupled_tanks``
    Two side-by-side tanks with a connecting pipe: two pump voltages -> two levels, square-root
    outflows and a signed square-root cross flow (two inputs, two outputs, cross-coupled).  T = 2 s.

and those of ``benchmarks/systems_more.py``: ``two_mass_backlash`` (two inputs, two outputs),
``bouc_wen`` (hysteresis), ``ph_deadtime`` (titration curve, 6 samples of dead time) and
``furnace`` (temperature in K and pressure in Pa: large offsets).

Every record gets white measurement noise of ``noise`` (default 1 %) of the clean output's
range on the outputs only (output-error noise, as in the benchmarks).  The same ``seed`` gives
identical records; the three records of one system use independent input realisations.

Used by ``benchmarks/bench_nonlinear.py`` and ``tests/test_nonlinear_systems.py``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from systems_more import MORE_SYSTEMS

from ebs_surrogate.data import Dataset

__all__ = ["SYSTEMS", "BenchmarkSystem", "make_records", "multisine"]

Vec = tuple[float, ...]
Rhs = Callable[[Vec, Vec], Vec]


@dataclass(frozen=True)
class BenchmarkSystem:
    """One simulated system: names, units, sample time, record lengths and its simulator.

    Parameters
    ----------
    name : str
        Short name (the key in :data:`SYSTEMS`).
    inputs, outputs : tuple of str
        Signal names.
    units : dict of str to str
        Unit of every signal.
    sample_time : float
        Seconds.
    lengths : tuple of int
        Samples of the train, validation and test records at full size.
    simulate : callable
        ``simulate(rng, n) -> (U, Y)`` of shapes ``(n, n_inputs)``, ``(n, n_outputs)``: a
        fresh input realisation and the noise-free output.
    nonlinear : bool
        ``True`` if the nonlinearity is strong enough that CANFIS should beat the ARX.
    input_delay : int
        Samples of dead time: the inputs first show in the outputs at lag ``input_delay + 1``.
    """

    name: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    units: dict[str, str]
    sample_time: float
    lengths: tuple[int, int, int]
    simulate: Callable[[np.random.Generator, int], tuple[np.ndarray, np.ndarray]]
    nonlinear: bool = True
    input_delay: int = 0


def multisine(
    rng: np.random.Generator, n: int, f_band: tuple[float, float], rms: float, offset: float = 0.0
) -> np.ndarray:
    """Random-phase multisine of ``n`` samples (one period), flat amplitude on the DFT bins.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the random phases.
    n : int
        Samples (the period).
    f_band : tuple of float
        Excited band as fractions of the sample rate, ``0 < lo <= hi < 0.5``.
    rms, offset : float
        Root-mean-square value and mean of the signal.
    """
    lo = max(1, int(np.ceil(f_band[0] * n)))
    hi = max(lo, int(np.floor(f_band[1] * n)))
    spec = np.zeros(n // 2 + 1, dtype=complex)
    spec[lo:hi + 1] = np.exp(2j * np.pi * rng.uniform(size=hi + 1 - lo))
    x = np.fft.irfft(spec, n)
    return offset + rms * x / np.sqrt(np.mean(x**2))


def _random_levels(
    rng: np.random.Generator, n: int, hold: tuple[int, int], lo: float, hi: float
) -> np.ndarray:
    """Piecewise-constant signal: uniform levels in ``[lo, hi]`` held ``hold`` samples."""
    out = np.empty(n)
    k = 0
    while k < n:
        length = int(rng.integers(hold[0], hold[1] + 1))
        out[k:k + length] = rng.uniform(lo, hi)
        k += length
    return out


def _rk4(rhs: Rhs, x0: Sequence[float], U: np.ndarray, ts: float, substeps: int) -> np.ndarray:
    """States at the sample instants of ``x' = rhs(x, u)`` with zero-order-hold input.

    ``rhs`` works on tuples of Python floats (much faster than small numpy arrays here).
    """
    x = tuple(float(v) for v in x0)
    h = ts / substeps
    out = np.empty((U.shape[0], len(x)))
    for k, row in enumerate(U.tolist()):
        out[k] = x
        u = tuple(row)
        for _ in range(substeps):
            k1 = rhs(x, u)
            k2 = rhs(tuple(a + 0.5 * h * b for a, b in zip(x, k1, strict=True)), u)
            k3 = rhs(tuple(a + 0.5 * h * b for a, b in zip(x, k2, strict=True)), u)
            k4 = rhs(tuple(a + h * b for a, b in zip(x, k3, strict=True)), u)
            x = tuple(a + h / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4)
                      for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True))
    return out


# -- cascaded tanks with overflow ------------------------------------------------------------

_TANK_TOP = 10.0


def _cascaded_tanks(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    ts, sub = 4.0, 8
    k1, k2, k3, k4, k5 = 0.050, 0.050, 0.045, 0.0235, 0.6
    # slow random-phase multisine like the benchmark's (bandwidth ~ 0.0144 Hz), 2-9 V
    u = np.clip(multisine(rng, n, (1.0 / n, 0.0144 * ts), 1.9, 5.5), 0.0, 10.0)
    x = np.array([3.0, 3.0])
    h = ts / sub
    x1s, x2s = np.empty(n), np.empty(n)
    for k in range(n):
        x1s[k], x2s[k] = x
        for _ in range(sub):  # explicit Euler with saturation: the overflow is a hard limit
            q_in = k4 * u[k]
            q1 = k1 * np.sqrt(max(x[0], 0.0))
            x1_new = x[0] + h * (q_in - q1)
            overflow = max(x1_new - _TANK_TOP, 0.0) / h  # flow that does not fit
            x1_new = min(x1_new, _TANK_TOP)
            q2 = k3 * np.sqrt(max(x[1], 0.0))
            x2_new = x[1] + h * (k2 / k1 * q1 + k5 * overflow - q2)
            x = np.array([max(x1_new, 0.0), min(max(x2_new, 0.0), _TANK_TOP)])
    return u[:, None], x2s[:, None]


# -- Silverbox-like Duffing oscillator --------------------------------------------------------


def _silverbox(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    fs = 610.35
    w0, zeta, a, b = 2 * np.pi * 60.0, 0.06, 10.0, (2 * np.pi * 60.0) ** 2
    u = multisine(rng, n, (1.0 / n, 200.0 / fs), 0.10)

    def rhs(x: Vec, uk: Vec) -> Vec:
        return (x[1], b * uk[0] - 2 * zeta * w0 * x[1] - w0**2 * (x[0] + a * x[0] ** 3))

    x = _rk4(rhs, (0.0, 0.0), u[:, None], 1.0 / fs, 4)
    return u[:, None], x[:, :1]


# -- Wiener-Hammerstein ----------------------------------------------------------------------


def _wiener_hammerstein(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    from scipy.signal import butter, lfilter

    fs = 51200.0
    bb, ab = butter(4, 10000.0 / (fs / 2))
    u = lfilter(bb, ab, rng.standard_normal(n + 200))[200:]
    u = 0.6 * u / np.std(u)
    # G1: first-order low pass at 3 kHz
    p1 = np.exp(-2 * np.pi * 3000.0 / fs)
    v = lfilter([1 - p1], [1.0, -p1], u)
    # static diode-like nonlinearity: linear for negative, saturating for positive inputs
    w = np.where(v > 0, 0.8 * np.tanh(v / 0.8 * 1.6) / 1.6, v) + 0.05 * v
    # G2: second-order resonance at 4 kHz, damping 0.3
    wn, zeta = 2 * np.pi * 4000.0 / fs, 0.3
    r, th = np.exp(-zeta * wn), wn * np.sqrt(1 - zeta**2)
    a2 = [1.0, -2 * r * np.cos(th), r**2]
    y = lfilter([sum(a2)], a2, w)
    return u[:, None], y[:, None]


# -- drive with Coulomb + viscous friction and stiction ----------------------------------------


def _friction_drive(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    ts, sub = 0.01, 20
    J, km, b, fc, fs_ = 0.01, 0.5, 0.05, 0.6, 0.8  # kg m2, N m/V, N m s, N m (Coulomb, static)
    u = _random_levels(rng, n, (20, 120), -4.0, 4.0)
    u = u + 0.4 * multisine(rng, n, (1.0 / n, 0.05), 1.0)  # some dither between the steps
    h = ts / sub
    w = 0.0
    out = np.empty(n)
    for k in range(n):
        out[k] = w
        tau = km * u[k]
        for _ in range(sub):
            if abs(w) < 1e-6 and abs(tau) <= fs_:  # stuck: static friction holds the drive
                w = 0.0
                continue
            direction = np.sign(w) if abs(w) >= 1e-6 else np.sign(tau)
            w_new = w + h / J * (tau - b * w - fc * direction)
            w = 0.0 if w_new * direction < 0 else w_new  # friction stops, never reverses
    return u[:, None], out[:, None]


# -- two coupled tanks (2 inputs, 2 outputs) ---------------------------------------------------


def _coupled_tanks(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    ts = 2.0
    c1, c2, c12, kp = 0.060, 0.070, 0.050, 0.020  # m^0.5/s, m/(V s)
    U = np.column_stack([_random_levels(rng, n, (20, 120), 0.5, 9.5),
                         _random_levels(rng, n, (20, 120), 0.5, 9.5)])

    def rhs(x: Vec, uk: Vec) -> Vec:
        h1, h2 = max(x[0], 0.0), max(x[1], 0.0)
        dh = h1 - h2
        q12 = c12 * math.copysign(math.sqrt(abs(dh)), dh)
        return (kp * uk[0] - c1 * math.sqrt(h1) - q12, kp * uk[1] - c2 * math.sqrt(h2) + q12)

    X = _rk4(rhs, (1.0, 1.0), U, ts, 4)
    return U, X


SYSTEMS: dict[str, BenchmarkSystem] = {
    s.name: s
    for s in (
        BenchmarkSystem("cascaded_tanks", ("pump",), ("level2",), {"pump": "V", "level2": "V"},
                        4.0, (1024, 1024, 1024), _cascaded_tanks),
        BenchmarkSystem("silverbox", ("u",), ("y",), {"u": "V", "y": "V"},
                        1.0 / 610.35, (8192, 4096, 8192), _silverbox),
        BenchmarkSystem("wiener_hammerstein", ("u",), ("y",), {"u": "V", "y": "V"},
                        1.0 / 51200.0, (16384, 8192, 16384), _wiener_hammerstein),
        BenchmarkSystem("friction_drive", ("voltage",), ("speed",),
                        {"voltage": "V", "speed": "rad/s"}, 0.01, (6000, 3000, 6000),
                        _friction_drive),
        BenchmarkSystem("coupled_tanks", ("pump1", "pump2"), ("level1", "level2"),
                        {"pump1": "V", "pump2": "V", "level1": "m", "level2": "m"},
                        2.0, (3000, 1500, 3000), _coupled_tanks),
    )
}
SYSTEMS.update((str(spec["name"]), BenchmarkSystem(**spec))  # type: ignore[arg-type]
               for spec in MORE_SYSTEMS)


def make_records(
    name: str, seed: int = 0, *, scale: float = 1.0, noise: float = 0.01
) -> tuple[Dataset, Dataset, Dataset]:
    """Train, validation and test records of system ``name``.

    Parameters
    ----------
    name : str
        A key of :data:`SYSTEMS`.
    seed : int
        Seed of the input realisations and the measurement noise.
    scale : float
        Fraction of the full record lengths (at least 300 samples each), for quick tests.
    noise : float
        Standard deviation of the output noise as a fraction of the clean output's range.

    Returns
    -------
    tuple of Dataset
        ``(train, validation, test)``, named ``"<name>-train.sim"`` etc.
    """
    system = SYSTEMS[name]
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3)]
    records = []
    for part, rng, full in zip(("train", "val", "test"), rngs, system.lengths, strict=True):
        n = max(300, int(round(full * scale)))
        U, Y = system.simulate(rng, n)
        span = Y.max(axis=0) - Y.min(axis=0)
        Y = Y + noise * span * rng.standard_normal(Y.shape)
        time = np.arange(n) * system.sample_time
        signals = {s: U[:, j] for j, s in enumerate(system.inputs)}
        signals.update({s: Y[:, j] for j, s in enumerate(system.outputs)})
        records.append(Dataset(time, signals, dict(system.units), f"{name}-{part}.sim"))
    return records[0], records[1], records[2]
