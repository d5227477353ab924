"""Simulation entry points that turn input profiles into Datasets, and the default data set."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..data import Dataset
from ..errors import DataError
from ..signals import SIGNAL_NAMES, unit_of
from ..units import SAMPLE_TIME
from .actuator import ActuatorPlant
from .controller import ModuleController
from .excitation import ident_demand, top_holds
from .maneuvers import pedal_profile
from .module import BrakeModule
from .params import PlantParams

__all__ = [
    "check_seed",
    "simulate_module",
    "simulate_actuator",
    "simulate_pressure_demand",
    "generate_default",
    "generate_ident",
    "generate_steps",
    "DEFAULT_SETS",
    "STEPS_SET",
    "IDENT_SETS",
    "EXPERIMENTS",
]

#: Default data sets: key -> (maneuver kind, duration in s).
DEFAULT_SETS: dict[str, tuple[str, float]] = {
    "train": ("mixed", 60.0),
    "val1": ("normal", 20.0),
    "val2": ("panic", 20.0),
    "val3": ("modulated", 20.0),
}

#: The default experiment's second training record, ``steps.csv``: (segment kinds of
#: :func:`~ebs_surrogate.plant.excitation.ident_demand`, duration in s, number of
#: :func:`~ebs_surrogate.plant.excitation.top_holds` after them).  Pressure-demand steps from
#: held levels, releases, fast applies and ramps through the production controller (the pedal
#: maneuvers of ``train.csv`` never drive the servo error as far as a step from rest does), then
#: long holds at 185-215 bar (without them the data end just below 200 bar).
STEPS_SET: tuple[tuple[str, ...], float, int] = (("step", "fast_apply", "ramp"), 60.0, 6)

#: Identification experiment (``generate --experiment ident``): key -> (source, duration in s).
#: ``ident`` sets are envelope-covering pressure demands (:mod:`.excitation`) through the
#: production controller; ``val1``-``val3`` are the default validation sets, unchanged.
IDENT_SETS: dict[str, tuple[str, float]] = {
    "train": ("ident", 90.0),
    "val1": ("default", 20.0),
    "val2": ("default", 20.0),
    "val3": ("default", 20.0),
    "val4": ("ident", 20.0),
}

#: Experiments of ``generate --experiment``: name -> one-line description.
EXPERIMENTS: dict[str, str] = {
    "default": "train.csv (60 s mixed pedal maneuvers), steps.csv (60 s of pressure-demand "
               "steps, fast applies and ramps, then 12 s of holds at 185-215 bar), "
               "val1-3.csv (20 s each)",
    "ident": "train.csv (90 s envelope excitation in closed loop), val1-3.csv (as default), "
             "val4.csv (20 s held-out envelope excitation)",
}


def _check_profile(values: np.ndarray, name: str, sample_time: float) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1 or arr.shape[0] < 2:
        raise DataError(f"`{name}` has shape {arr.shape}, expected (n_samples,) with n >= 2")
    if not np.all(np.isfinite(arr)):
        raise DataError(f"`{name}` contains non-finite values")
    if not (np.isfinite(sample_time) and sample_time > 0.0):
        raise DataError(f"`sample_time` must be a positive finite time, got {sample_time!r}")
    return arr


def _noise(params: PlantParams, n: int, seed: int | None, noise: bool) -> np.ndarray:
    """Sensor errors of shape (5, n): pedal mm, mc bar, pressure bar, position mm, current A."""
    if not noise:
        return np.zeros((5, n))
    rng = np.random.default_rng(seed)
    scale = np.array(
        [
            params.noise_pedal_mm,
            params.noise_mc_bar,
            params.noise_pressure_bar,
            params.noise_position_mm,
            params.noise_current_A,
        ]
    )
    return rng.standard_normal((5, n)) * scale[:, None]


def _dataset(time: np.ndarray, cols: dict[str, np.ndarray], name: str) -> Dataset:
    return Dataset(time, cols, {k: unit_of(k) for k in cols}, name=name)


def _actuator_columns(
    params: PlantParams, pos: np.ndarray, pres: np.ndarray, cur: np.ndarray, err: np.ndarray
) -> dict[str, np.ndarray]:
    pos_meas = pos + err[3]
    return {
        "plunger_position": pos_meas,
        "actuator_volume": params.area_m2 * 1e3 * pos_meas,  # mm * m2 * 1e3 = cm3
        "actuator_pressure": pres + err[2],
        "motor_current": cur + err[4],
    }


def simulate_module(
    pedal_travel_mm: np.ndarray,
    *,
    sample_time: float = SAMPLE_TIME,
    params: PlantParams | None = None,
    seed: int | None = 0,
    noise: bool = True,
    name: str = "",
) -> Dataset:
    """Simulate the whole brake module driven by a pedal-travel profile.

    Parameters
    ----------
    pedal_travel_mm : ndarray of shape (n_samples,)
        True pedal travel in mm at each sample.
    sample_time : float
        Sample time in s (the module's controller rate, default 1 kHz).
    params : PlantParams, optional
        Plant parameters (default ``PlantParams()``).
    seed : int or None
        Seed of ``numpy.random.default_rng`` for the sensor noise.
    noise : bool
        Add sensor noise (the controller then sees the noisy sensors, as in a real module).
    name : str
        Name of the returned dataset.

    Returns
    -------
    Dataset
        ``time`` (s) and the 8 signals of :data:`ebs_surrogate.signals.SIGNAL_NAMES`, units
        from the signal table. ``pressure_demand`` and ``plunger_cmd`` are internal and
        noise-free (computed from the noisy sensors); ``actuator_volume`` is derived from the
        measured plunger position.
    """
    pedal = _check_profile(pedal_travel_mm, "pedal_travel_mm", sample_time)
    p = params if params is not None else PlantParams()
    n = pedal.shape[0]
    err = _noise(p, n, seed, noise)
    module = BrakeModule(p)
    act = module.actuator
    mc = np.empty(n)
    dem = np.empty(n)
    cmd = np.empty(n)
    pos = np.empty(n)
    pres = np.empty(n)
    cur = np.empty(n)
    e_ped, e_mc, e_p = err[0].tolist(), err[1].tolist(), err[2].tolist()
    step = module.step
    for k, travel in enumerate(pedal.tolist()):
        x = act.get_state()
        pos[k] = x[0]
        pres[k] = x[4]
        cur[k] = x[2]
        step(travel, sample_time, e_ped[k], e_mc[k], e_p[k])
        mc[k] = module.mc_pressure
        dem[k] = module.pressure_demand
        cmd[k] = module.plunger_cmd
    cols = {
        "pedal_travel": pedal + err[0],
        "mc_pressure": mc + err[1],
        "pressure_demand": dem,
        "plunger_cmd": cmd,
    }
    cols.update(_actuator_columns(p, pos * 1e3, pres * 1e-5, cur, err))
    cols = {k: cols[k] for k in SIGNAL_NAMES}
    return _dataset(np.arange(n) * sample_time, cols, name)


def simulate_actuator(
    plunger_cmd_mm: np.ndarray,
    *,
    sample_time: float = SAMPLE_TIME,
    params: PlantParams | None = None,
    seed: int | None = 0,
    noise: bool = True,
    name: str = "",
) -> Dataset:
    """Simulate the actuator alone, driven by a plunger-command profile.

    Parameters
    ----------
    plunger_cmd_mm : ndarray of shape (n_samples,)
        Plunger position command in mm, held over each sample.
    sample_time, params, seed, noise, name
        As for :func:`simulate_module`.

    Returns
    -------
    Dataset
        ``time`` and ``plunger_cmd``, ``plunger_position``, ``actuator_volume``,
        ``actuator_pressure``, ``motor_current``.
    """
    u = _check_profile(plunger_cmd_mm, "plunger_cmd_mm", sample_time)
    p = params if params is not None else PlantParams()
    n = u.shape[0]
    err = _noise(p, n, seed, noise)
    act = ActuatorPlant(p)
    pos = np.empty(n)
    pres = np.empty(n)
    cur = np.empty(n)
    for k, c in enumerate(u.tolist()):
        x = act.get_state()
        pos[k] = x[0]
        pres[k] = x[4]
        cur[k] = x[2]
        act.step(c, sample_time)
    cols = {"plunger_cmd": u}
    cols.update(_actuator_columns(p, pos * 1e3, pres * 1e-5, cur, err))
    return _dataset(np.arange(n) * sample_time, cols, name)


def simulate_pressure_demand(
    demand_bar: np.ndarray,
    *,
    sample_time: float = SAMPLE_TIME,
    params: PlantParams | None = None,
    seed: int | None = None,
    noise: bool = False,
    name: str = "",
) -> Dataset:
    """Simulate the production boost controller + actuator driven by a pressure demand.

    Parameters
    ----------
    demand_bar : ndarray of shape (n_samples,)
        Pressure demand in bar.
    sample_time, params, seed, noise, name
        As for :func:`simulate_module` (noise off by default).

    Returns
    -------
    Dataset
        ``time`` and ``pressure_demand``, ``plunger_cmd``, ``plunger_position``,
        ``actuator_volume``, ``actuator_pressure``, ``motor_current``.
    """
    dem = _check_profile(demand_bar, "demand_bar", sample_time)
    p = params if params is not None else PlantParams()
    n = dem.shape[0]
    err = _noise(p, n, seed, noise)
    act = ActuatorPlant(p)
    ctrl = ModuleController(p)
    e_p = err[2].tolist()
    cmd = np.empty(n)
    pos = np.empty(n)
    pres = np.empty(n)
    cur = np.empty(n)
    for k, d in enumerate(dem.tolist()):
        x = act.get_state()
        pos[k] = x[0]
        pres[k] = x[4]
        cur[k] = x[2]
        c = ctrl.update(d, x[4] * 1e-5 + e_p[k], sample_time)
        cmd[k] = c
        act.step(c, sample_time)
    cols = {"pressure_demand": dem, "plunger_cmd": cmd}
    cols.update(_actuator_columns(p, pos * 1e3, pres * 1e-5, cur, err))
    return _dataset(np.arange(n) * sample_time, cols, name)


def check_seed(seed: int) -> int:
    """``seed`` if it is a whole number >= 0 (what ``numpy.random.default_rng`` takes).

    Raises
    ------
    DataError
        Naming ``seed`` otherwise.
    """
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise DataError(f"seed: must be a whole number >= 0, got {seed!r}", argument="seed")
    return int(seed)


def generate_default(seed: int = 0) -> dict[str, Dataset]:
    """Generate the default training and validation sets (1 kHz, with sensor noise).

    Parameters
    ----------
    seed : int
        Root seed; each set gets its own child of ``numpy.random.SeedSequence(seed)`` for its
        maneuver and its sensor noise.

    Returns
    -------
    dict of str to Dataset
        ``"train"`` (mixed, 60 s), ``"val1"`` (normal stops, 20 s), ``"val2"`` (panic stops and
        hard releases, 20 s), ``"val3"`` (modulated braking, 20 s).
    """
    seed = check_seed(seed)
    children = np.random.SeedSequence(seed).spawn(len(DEFAULT_SETS))
    return {key: _default_set(key, child) for key, child in zip(DEFAULT_SETS, children,
                                                                strict=True)}


def _default_set(key: str, child: np.random.SeedSequence) -> Dataset:
    kind, duration = DEFAULT_SETS[key]
    ss_maneuver, ss_noise = child.spawn(2)
    pedal = pedal_profile(kind, duration, np.random.default_rng(ss_maneuver))
    noise_seed = int(ss_noise.generate_state(1)[0])
    return simulate_module(pedal, seed=noise_seed, name=key)


def generate_ident(seed: int = 0, *, only: Sequence[str] | None = None) -> dict[str, Dataset]:
    """Generate the identification experiment (1 kHz, with sensor noise).

    Parameters
    ----------
    seed : int
        Root seed.  ``val1``-``val3`` use the same children of ``SeedSequence(seed)`` as
        :func:`generate_default` (byte-identical files); the envelope sets use further children.
    only : sequence of str, optional
        Keys of :data:`IDENT_SETS` to simulate (default all); each set is the same whichever
        others are simulated.

    Returns
    -------
    dict of str to Dataset
        ``"train"`` (90 s) and ``"val4"`` (20 s): random pressure demands over 0-200 bar
        (:func:`~ebs_surrogate.plant.excitation.ident_demand`) through the production boost
        controller and the actuator, with the sensor noise of the default data (the controller
        sees the noisy pressure); columns ``pressure_demand``, ``plunger_cmd``,
        ``plunger_position``, ``actuator_volume``, ``actuator_pressure``, ``motor_current``.
        ``"val1"``-``"val3"``: the default validation sets.
    """
    seed = check_seed(seed)
    children = np.random.SeedSequence(seed).spawn(len(DEFAULT_SETS) + 2)
    default_child = dict(zip(DEFAULT_SETS, children, strict=False))
    ident_children = iter(children[len(DEFAULT_SETS):])
    out: dict[str, Dataset] = {}
    wanted = set(IDENT_SETS if only is None else only)
    unknown = sorted(wanted - set(IDENT_SETS))
    if unknown:
        raise DataError(f"`only`: unknown set {unknown[0]!r}; known: {', '.join(IDENT_SETS)}")
    for key, (source, duration) in IDENT_SETS.items():
        child = default_child[key] if source == "default" else next(ident_children)
        if key not in wanted:
            continue
        if source == "default":
            out[key] = _default_set(key, child)
            continue
        out[key] = _envelope_set(key, child, duration)
    return out


def _envelope_set(key: str, child: np.random.SeedSequence, duration: float,
                  kinds: Sequence[str] | None = None) -> Dataset:
    """A random pressure demand through the production controller, with sensor noise."""
    ss_demand, ss_noise = child.spawn(2)
    demand = ident_demand(duration, np.random.default_rng(ss_demand), kinds=kinds)
    noise_seed = int(ss_noise.generate_state(1)[0])
    return simulate_pressure_demand(demand, seed=noise_seed, noise=True, name=key)


def generate_steps(seed: int = 0) -> Dataset:
    """Generate ``steps.csv``, the default experiment's second training record.

    Parameters
    ----------
    seed : int
        Root seed: the record uses the child of ``numpy.random.SeedSequence(seed)`` after those
        of :func:`generate_ident`, so every other set stays the same.

    Returns
    -------
    Dataset
        About 72 s at 1 kHz with the sensor noise of the default data, through the production
        boost controller and the actuator (:data:`STEPS_SET`): 60 s of pressure-demand steps
        from held levels to random levels (releases included), fast applies from rest ending at
        20-80 bar and ramps at 100-3000 bar/s, then six holds of 1-2 s at 185-215 bar, reached
        from the last hold or from a held level in 0-160 bar; the columns of
        :func:`generate_ident`'s envelope sets.
    """
    seed = check_seed(seed)
    child = np.random.SeedSequence(seed).spawn(len(DEFAULT_SETS) + 3)[-1]
    kinds, duration, n_top = STEPS_SET
    ss_demand, ss_noise, ss_top = child.spawn(3)
    demand = np.concatenate([
        ident_demand(duration, np.random.default_rng(ss_demand), kinds=kinds),
        top_holds(n_top, np.random.default_rng(ss_top))])
    noise_seed = int(ss_noise.generate_state(1)[0])
    return simulate_pressure_demand(demand, seed=noise_seed, noise=True, name="steps")
