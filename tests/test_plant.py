"""Tests of the reference brake module (physics plant)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ebs_surrogate.data import read_csv, write_csv
from ebs_surrogate.errors import DataError
from ebs_surrogate.plant import (
    DEFAULT_SETS,
    MANEUVER_KINDS,
    ActuatorPlant,
    PlantParams,
    generate_ident,
    pedal_profile,
    simulate_actuator,
    simulate_module,
    simulate_pressure_demand,
    volume_demand_m3,
)
from ebs_surrogate.plant.reference import simulate_actuator_reference
from ebs_surrogate.signals import SIGNAL_NAMES, unit_of

TS = 1e-3


@pytest.fixture(scope="module")
def default_sets(reference_dir):
    """The default sets as ``ebs-surrogate generate`` wrote them (generated once per session)."""
    return {key: read_csv(reference_dir / f"{key}.csv") for key in DEFAULT_SETS}


def _step(p0: float, p1: float, n_before: int = 200, n_after: int = 800) -> np.ndarray:
    dem = np.full(n_before + n_after, p1)
    dem[:n_before] = p0
    return dem


# --- static curves -------------------------------------------------------------------------


def test_volume_demand_matches_plant_md():
    p = PlantParams()
    assert volume_demand_m3(p, 100e5) * 1e6 == pytest.approx(5.6, abs=0.1)
    assert volume_demand_m3(p, 200e5) * 1e6 == pytest.approx(7.3, abs=0.2)


def test_pedal_simulator_figures():
    d = simulate_module(np.linspace(0.0, 80.0, 2001), noise=False)
    mc = d["mc_pressure"]
    assert mc[1000] == pytest.approx(6.3 * 1.04, rel=0.05)  # 40 mm, apply branch
    assert mc[-1] == pytest.approx(27.4 * 1.04, rel=0.05)  # 80 mm


# --- production controller sanity ----------------------------------------------------------


def test_step_0_to_100_bar():
    d = simulate_pressure_demand(_step(0.0, 100.0))
    p = d["actuator_pressure"][200:]
    t90 = np.argmax(p >= 90.0) * TS
    assert 0.060 <= t90 <= 0.150
    assert p.max() <= 105.0
    assert p[-1] == pytest.approx(100.0, abs=1.0)


def test_release_100_to_10_bar():
    dem = np.concatenate([_step(0.0, 100.0, 100, 500), np.full(600, 10.0)])
    d = simulate_pressure_demand(dem)
    p = d["actuator_pressure"][600:]
    assert p[0] == pytest.approx(100.0, abs=1.0)
    # within 10 % of the step (9 bar) of the final value 10 bar
    t_band = np.argmax(np.abs(p - 10.0) <= 9.0) * TS
    assert t_band < 0.100
    assert np.all(np.abs(p[300:] - 10.0) <= 1.0)


def test_steady_volume_increases_with_pressure():
    levels = [5.0, 20.0, 50.0, 80.0, 120.0, 160.0, 200.0]
    dem = np.concatenate([np.full(600, lv) for lv in levels])
    d = simulate_pressure_demand(dem)
    ends = np.arange(1, len(levels) + 1) * 600 - 1
    vol, pres = d["actuator_volume"][ends], d["actuator_pressure"][ends]
    assert np.allclose(pres, levels, atol=1.5)
    assert np.all(np.diff(vol) > 0.0)
    assert vol[-2] == pytest.approx(volume_demand_m3(PlantParams(), 160e5) * 1e6, abs=0.2)


def test_stall_pressure_near_230_bar_at_current_limit():
    cmd = np.minimum(np.arange(7000) * 0.005, 39.0)  # far beyond the reachable travel
    d = simulate_actuator(cmd, noise=False)
    p = d["actuator_pressure"]
    assert p[-1] == pytest.approx(230.0, rel=0.10)
    assert abs(p[-1] - p[-1000]) < 1.0  # steady
    assert d["motor_current"][-1] == pytest.approx(PlantParams().i_max_A, rel=1e-6)


@pytest.mark.parametrize("kind", MANEUVER_KINDS)
def test_pressure_never_below_limit(kind):
    pedal = pedal_profile(kind, 12.0, np.random.default_rng(3))
    d = simulate_module(pedal, noise=False)
    assert d["actuator_pressure"].min() >= -0.5
    assert d["plunger_position"].min() >= 0.0
    assert d["plunger_position"].max() <= PlantParams().stroke_m * 1e3


def test_closed_circuit_returns_to_the_same_pressure():
    """Fast releases into cavitation with the port closed lose no fluid.

    Five cycles: hold the plunger at 10 mm, then pull it back fast to 2 mm (the chamber goes to
    about -0.45 bar, the port at 0.3 mm stays closed).  The fluid in the circuit is then the same
    at every 10 mm hold, so the pressure is too.  The linear chamber step of earlier versions
    froze the cavitation compliance over a sub-step and lost fluid on every such release: the
    hold pressure fell from 37.7 to 33.5 bar over the same five cycles.
    """
    plant = ActuatorPlant()
    held, lowest = [], []
    for _ in range(5):
        for _ in range(400):
            plant.step(10.0, TS)
        held.append(plant.outputs()["actuator_pressure"])
        low = np.inf
        for _ in range(150):
            plant.step(2.0, TS)
            low = min(low, plant.outputs()["actuator_pressure"])
        lowest.append(low)
    assert max(lowest) < -0.3  # every release reached cavitation
    assert held[0] > 30.0
    assert max(held) - min(held) < 0.01  # bar


def test_pressure_tracks_demand_in_module():
    pedal = pedal_profile("normal", 10.0, np.random.default_rng(5))
    d = simulate_module(pedal, noise=False)
    err = d["actuator_pressure"] - d["pressure_demand"]
    assert np.sqrt(np.mean(err**2)) < 5.0


# --- data sets -----------------------------------------------------------------------------


def test_default_sets_signals_units_lengths(default_sets):
    assert set(default_sets) == {"train", "val1", "val2", "val3"}
    for key, ds in default_sets.items():
        assert ds.columns == SIGNAL_NAMES
        assert all(ds.units[n] == unit_of(n) for n in SIGNAL_NAMES)
        assert ds.duration >= (60.0 if key == "train" else 20.0) - 1e-9
        assert ds.sample_time == pytest.approx(TS)
        assert np.all(np.isfinite(ds.matrix(SIGNAL_NAMES)))
    train = default_sets["train"]
    assert train["pressure_demand"].max() > 140.0
    assert abs(train["pedal_travel"][:200]).max() < 0.5  # at rest at the start


@pytest.mark.slow
def test_generate_default_depends_on_the_seed_alone(reference_dir, tmp_path):
    # test_cli compares a second `generate` of seed 0 byte for byte with the first; here one
    # record (20 s instead of 120 s of simulation): generate_ident, which documents the same
    # child seeds, writes the same val2 as `generate`, and another seed another record.
    again = generate_ident(0, only=("val2",))["val2"]
    other = generate_ident(1, only=("val2",))["val2"]
    write_csv(again, tmp_path / "val2.csv")
    assert (tmp_path / "val2.csv").read_bytes() == (reference_dir / "val2.csv").read_bytes()
    assert not np.array_equal(again["pedal_travel"], other["pedal_travel"])


def test_pedal_profile_shape_and_rest():
    for kind in MANEUVER_KINDS:
        prof = pedal_profile(kind, 8.0, np.random.default_rng(1))
        assert prof.shape == (8001,)
        assert np.all(prof[:200] == 0.0) and prof[-1] == 0.0
        assert prof.max() > 5.0
    with pytest.raises(DataError, match="`kind` must be one of"):
        pedal_profile("drift", 8.0, np.random.default_rng(1))


def test_noise_level():
    d = simulate_module(np.zeros(3000), seed=4)
    assert np.std(d["actuator_pressure"]) == pytest.approx(0.3, rel=0.15)
    assert np.std(d["pedal_travel"]) == pytest.approx(0.05, rel=0.15)
    assert np.all(d["pressure_demand"] == 0.0)


# --- actuator API --------------------------------------------------------------------------


def test_get_set_state_bit_identical():
    a = ActuatorPlant()
    for k in range(150):
        a.step(12.0 if k < 100 else 4.0)
    saved = a.get_state()
    assert all(type(v) is float for v in saved)
    for _ in range(30):
        a.step(9.0)
    first = (a.get_state(), a.outputs())
    a.set_state(saved)
    for _ in range(30):
        a.step(9.0)
    assert a.get_state() == first[0]
    assert a.outputs() == first[1]
    with pytest.raises(DataError, match="expected 7"):
        a.set_state((0.0, 1.0))


def test_outputs_and_reset():
    a = ActuatorPlant()
    for _ in range(200):
        a.step(10.0)
    out = a.outputs()
    assert out["plunger_position"] == pytest.approx(10.0, abs=0.05)
    assert out["actuator_volume"] == pytest.approx(PlantParams().area_m2 * 1e-2 * 1e6, rel=0.01)
    assert out["actuator_pressure"] > 10.0
    a.reset()
    assert a.get_state() == (0.0,) * 7
    with pytest.raises(DataError, match="`sample_time`"):
        a.step(1.0, sample_time=0.0)


def test_params_validation():
    with pytest.raises(DataError, match="bore_m"):
        PlantParams(bore_m=-1.0)
    p = dataclasses.replace(PlantParams(), v_bat_V=10.5)
    assert p.v_bat_V == 10.5


# --- integrator accuracy -------------------------------------------------------------------


def test_fast_integrator_matches_solve_ivp():
    """Fixed-step scheme (0.25 ms) vs LSODA (rtol 1e-8): max |dp| < 3 bar, rms < 0.5 bar.

    Same equations with the smooth apply/back-drive switch (w_eta = 2 rad/s); the remaining
    difference is first order in the sub-step (servo sampling, linearly implicit hydraulics).
    """
    t = np.arange(450) * TS
    cmd = np.interp(t, [0, 0.02, 0.12, 0.25, 0.3, 0.4, 0.45], [0, 0, 14, 14, 6, 16, 16])
    p = PlantParams(w_eta_rad_s=2.0)
    ref = simulate_actuator_reference(cmd, params=p)
    fast = simulate_actuator(cmd, params=p, noise=False)
    dp = fast["actuator_pressure"] - ref[:, 4] * 1e-5
    ds = fast["plunger_position"] - ref[:, 0] * 1e3
    assert np.abs(dp).max() < 3.0
    assert np.sqrt(np.mean(dp**2)) < 0.5
    assert np.abs(ds).max() < 0.1


def test_volume_demand_compliance_is_the_derivative():
    from ebs_surrogate.plant.params import volume_demand_compliance_m3_per_Pa

    for params in (PlantParams(), PlantParams(stroke_m=0.015)):  # second: stroke runs out
        for p in (1e5, 20e5, 100e5, 190e5):
            h = 1.0
            fd = (volume_demand_m3(params, p + h) - volume_demand_m3(params, p - h)) / (2 * h)
            assert volume_demand_compliance_m3_per_Pa(params, p) == pytest.approx(fd, rel=1e-5)
