"""More simulated benchmark systems, of kinds ``systems.py`` did not have.

Registered in :data:`systems.SYSTEMS` by ``systems.py`` (this module needs numpy only, so that
it does not import ``systems`` back):

``two_mass_backlash``
    Two masses, each on a spring to the ground (the second one hardening, cubic), coupled by a
    stiff spring with a backlash gap of 1 mm; a force on each mass (independent random-phase
    multisines, 0.1-20 Hz), both positions measured in metres (a centimetre or two: small
    numbers).  Two inputs, two outputs, cross-coupled; modes at 3 and 12 Hz, 5 % damped.
    T = 10 ms.
``two_mass_linear``
    The same without backlash and hardening: a linear system that lags 1 and 2 describe
    exactly (the ARX of the noise-free records fits 100 %), for a linear model's free-run fit
    under output noise; not ``nonlinear``.
``bouc_wen``
    The Bouc-Wen hysteretic oscillator (parameters of the nonlinearbenchmark.org Bouc-Wen
    benchmark): ``m y'' + c y' + k y + z = u``, ``z' = a y' - b (g |y'| z + d y' |z|)``, a
    force multisine of 5-150 Hz and 50 N rms, displacement in m.  T = 1/750 s.
``ph_deadtime``
    pH neutralisation: an acid stream (strong acid and an acetate buffer) at constant flow and a
    base stream of pumped flow (mL/s) into a stirred tank; the base reaches the tank through a
    pipe of 6 samples' dead time, and the pH is the static titration curve (charge balance) of
    the tank's concentrations, steep near neutrality.  Held random pump levels crossing the
    equivalence flow.  The base flow first shows in the pH at lag 7.  T = 5 s.
``furnace``
    A heater (W) in a furnace losing heat by convection and radiation (``T^4``), temperature in
    K, and the pressure (Pa) of a sealed gas volume inside that follows the temperature with a
    lag: slow, both outputs far from zero (about 700 K and 2.4e5 Pa) with a variation much
    smaller than the level.  One input, two outputs.  T = 2 s.

Every simulator starts from a warm-up of its own input, so that a record does not begin with
the start-up transient.  Each returns ``(U, Y)`` from ``(rng, n)``, as ``systems.py`` expects.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["MORE_SYSTEMS"]

State = list[float]


def _phase_multisine(rng: np.random.Generator, n: int, band: tuple[float, float],
                     rms: float) -> np.ndarray:
    """Random-phase multisine over ``band`` (fractions of the sample rate), zero mean."""
    k = np.arange(n // 2 + 1)
    lines = (k >= max(1, band[0] * n)) & (k <= band[1] * n)
    spec = np.where(lines, np.exp(2j * np.pi * rng.uniform(size=k.size)), 0.0)
    x = np.fft.irfft(spec, n)
    return rms * x / np.sqrt(np.mean(x**2))


def _held_levels(rng: np.random.Generator, n: int, hold: tuple[int, int],
                 lo: float, hi: float) -> np.ndarray:
    """Levels uniform in ``[lo, hi]``, each held a random number of samples in ``hold``."""
    lengths = rng.integers(hold[0], hold[1] + 1, size=n // hold[0] + 1)
    levels = rng.uniform(lo, hi, size=lengths.size)
    return np.repeat(levels, lengths)[:n]


def _integrate(rhs: Callable[[State, list[float]], State], x0: State, U: np.ndarray,
               ts: float, substeps: int) -> np.ndarray:
    """Classic RK4 of ``x' = rhs(x, u)``, input held over each sample; states at the samples."""
    h = ts / substeps
    x = list(x0)
    out = np.empty((U.shape[0], len(x)))
    for k, u in enumerate(U.tolist()):
        out[k] = x
        for _ in range(substeps):
            a = rhs(x, u)
            b = rhs([xi + 0.5 * h * di for xi, di in zip(x, a, strict=True)], u)
            c = rhs([xi + 0.5 * h * di for xi, di in zip(x, b, strict=True)], u)
            d = rhs([xi + h * di for xi, di in zip(x, c, strict=True)], u)
            x = [xi + h / 6.0 * (p + 2.0 * q + 2.0 * r + s)
                 for xi, p, q, r, s in zip(x, a, b, c, d, strict=True)]
    return out


# -- two masses, backlash coupling, hardening spring ----------------------------------------


def _two_mass(rng: np.random.Generator, n: int, *, hardening: float = 1.0e6,
              gap: float = 0.5e-3) -> tuple[np.ndarray, np.ndarray]:
    """The two masses; ``hardening`` in N/m^3 (mass 2 to ground), ``gap`` half the backlash."""
    ts, warm = 0.01, 400
    m1, m2 = 1.0, 0.5  # kg
    k1, k2 = 400.0, 300.0  # N/m to ground
    c1, c2 = 2.0, 1.5  # N s/m to ground
    kc, cc = 2000.0, 0.5  # coupling N/m, N s/m
    F = np.column_stack([_phase_multisine(rng, n + warm, (0.1 * ts, 20.0 * ts), 3.0),
                         _phase_multisine(rng, n + warm, (0.1 * ts, 20.0 * ts), 2.0)])

    def rhs(x: State, u: list[float]) -> State:
        x1, v1, x2, v2 = x
        d = x1 - x2
        spring = kc * (d - gap if d > gap else d + gap if d < -gap else 0.0)
        fc = spring + cc * (v1 - v2)
        return [v1, (u[0] - k1 * x1 - c1 * v1 - fc) / m1,
                v2, (u[1] - k2 * x2 - hardening * x2**3 - c2 * v2 + fc) / m2]

    X = _integrate(rhs, [0.0, 0.0, 0.0, 0.0], F, ts, 8)
    return F[warm:], X[warm:, ::2]


def _two_mass_backlash(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    return _two_mass(rng, n)


def _two_mass_linear(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    return _two_mass(rng, n, hardening=0.0, gap=0.0)


# -- Bouc-Wen hysteresis ----------------------------------------------------------------------


def _bouc_wen(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    fs, warm = 750.0, 500
    m, c, k = 2.0, 10.0, 5.0e4  # kg, N s/m, N/m
    alpha, beta, gamma, delta = 5.0e4, 1.0e3, 0.8, -1.1  # nu = 1
    u = _phase_multisine(rng, n + warm, (5.0 / fs, 150.0 / fs), 50.0)

    def rhs(x: State, uk: list[float]) -> State:
        y, v, z = x
        return [v, (uk[0] - c * v - k * y - z) / m,
                alpha * v - beta * (gamma * abs(v) * z + delta * v * abs(z))]

    X = _integrate(rhs, [0.0, 0.0, 0.0], u[:, None], 1.0 / fs, 10)
    return u[warm:, None], X[warm:, :1]


# -- pH neutralisation with dead time --------------------------------------------------------

_KW, _KA = 1.0e-14, 1.8e-5  # water, acetic acid


def _ph_of(strong: np.ndarray, weak: np.ndarray, base: np.ndarray) -> np.ndarray:
    """pH of the charge balance ``H + Na = Kw/H + Cl + Ac*Ka/(Ka + H)`` (bisection in pH)."""
    lo, hi = np.zeros_like(strong), np.full_like(strong, 14.0)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        h = 10.0 ** -mid
        excess = h + base - _KW / h - strong - weak * _KA / (_KA + h)  # decreasing in pH
        lo, hi = np.where(excess > 0, mid, lo), np.where(excess > 0, hi, mid)
    return 0.5 * (lo + hi)


def _ph_deadtime(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    ts, warm, delay = 5.0, 200, 6
    vol, qa = 2.0, 0.02  # L, L/s acid stream
    ca, cw, cb = 2.0e-3, 2.0e-3, 0.02  # mol/L: strong acid, acetate, base
    # equivalence at qb = qa (ca + cw) / cb = 4 mL/s
    u = _held_levels(rng, n + warm + delay, (8, 60), 1.0, 7.0)  # mL/s
    u = u + _phase_multisine(rng, u.size, (0.002, 0.05), 0.15)
    pipe = np.concatenate([np.full(delay, u[0]), u[:-delay]])  # what enters the tank

    def rhs(x: State, uk: list[float]) -> State:
        qb = 1e-3 * max(uk[0], 0.0)
        q = qa + qb
        return [(qa * ca - q * x[0]) / vol, (qa * cw - q * x[1]) / vol,
                (qb * cb - q * x[2]) / vol]

    X = _integrate(rhs, [ca / 2, cw / 2, cb / 20], pipe[:, None], ts, 2)
    ph = _ph_of(X[:, 0], X[:, 1], X[:, 2])
    return u[warm + delay:, None], ph[warm + delay:, None]


# -- furnace: radiation, K and Pa --------------------------------------------------------------


def _furnace(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    ts, warm = 2.0, 600
    cap, ha, rad, t_amb = 2400.0, 3.0, 3.63e-9, 293.15  # J/K, W/K, W/K^4 (eps sigma A), K
    tau_gas, p_ref = 40.0, 1.0e5 / 293.15  # s; Pa/K of the sealed gas (p = p_ref T_gas)
    P = _held_levels(rng, n + warm, (60, 300), 1500.0, 3500.0)
    P = P + _phase_multisine(rng, P.size, (0.0005, 0.05), 60.0)

    def rhs(x: State, uk: list[float]) -> State:
        t, tg = x
        loss = ha * (t - t_amb) + rad * (t**4 - t_amb**4)
        return [(uk[0] - loss) / cap, (t - tg) / tau_gas]

    X = _integrate(rhs, [700.0, 700.0], P[:, None], ts, 2)
    Y = np.column_stack([X[:, 0], p_ref * X[:, 1]])
    return P[warm:, None], Y[warm:]


#: Keyword arguments of ``systems.BenchmarkSystem`` for each new system.
MORE_SYSTEMS: tuple[dict[str, object], ...] = (
    {"name": "two_mass_backlash", "inputs": ("force1", "force2"), "outputs": ("x1", "x2"),
     "units": {"force1": "N", "force2": "N", "x1": "m", "x2": "m"}, "sample_time": 0.01,
     "lengths": (6000, 3000, 6000), "simulate": _two_mass_backlash},
    {"name": "two_mass_linear", "inputs": ("force1", "force2"), "outputs": ("x1", "x2"),
     "units": {"force1": "N", "force2": "N", "x1": "m", "x2": "m"}, "sample_time": 0.01,
     "lengths": (6000, 3000, 6000), "simulate": _two_mass_linear, "nonlinear": False},
    {"name": "bouc_wen", "inputs": ("force",), "outputs": ("y",),
     "units": {"force": "N", "y": "m"}, "sample_time": 1.0 / 750.0,
     "lengths": (8192, 4096, 8192), "simulate": _bouc_wen},
    {"name": "ph_deadtime", "inputs": ("base_flow",), "outputs": ("ph",),
     "units": {"base_flow": "mL/s", "ph": "1"}, "sample_time": 5.0,
     "lengths": (4000, 2000, 4000), "simulate": _ph_deadtime, "input_delay": 6},
    {"name": "furnace", "inputs": ("heater",), "outputs": ("temperature", "pressure"),
     "units": {"heater": "W", "temperature": "K", "pressure": "Pa"}, "sample_time": 2.0,
     "lengths": (6000, 3000, 6000), "simulate": _furnace},
)
