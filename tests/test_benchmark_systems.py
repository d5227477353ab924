"""The simulated systems of ``benchmarks/systems_more.py``: deterministic, finite, as described.

Short records only (no training here): each test takes well under a second.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import systems_more  # noqa: E402
from systems import SYSTEMS, make_records  # noqa: E402

NEW = ("two_mass_backlash", "two_mass_linear", "bouc_wen", "ph_deadtime", "furnace")


@pytest.mark.parametrize("name", NEW)
def test_records_are_deterministic_finite_and_distinct(name: str) -> None:
    a = make_records(name, seed=3, scale=0.05)
    b = make_records(name, seed=3, scale=0.05)
    c = make_records(name, seed=4, scale=0.05)
    system = SYSTEMS[name]
    for ra, rb, rc in zip(a, b, c, strict=True):
        assert len(ra.time) >= 300
        for s in system.inputs + system.outputs:
            x = np.asarray(ra.signals[s])
            assert np.all(np.isfinite(x)) and np.ptp(x) > 0
            assert np.array_equal(x, np.asarray(rb.signals[s]))
            assert not np.array_equal(x, np.asarray(rc.signals[s]))
        assert ra.time[1] - ra.time[0] == pytest.approx(system.sample_time)


def _arx22_free_run_fit(name: str) -> float:
    """Free-run fit on the test record of the least-squares ARX with lags 1, 2 (no noise)."""
    system = SYSTEMS[name]
    train, _, test = make_records(name, seed=0, scale=0.2, noise=0.0)

    def columns(rec: object) -> tuple[np.ndarray, np.ndarray]:
        sig = rec.signals  # type: ignore[attr-defined]
        return (np.column_stack([sig[s] for s in system.inputs]),
                np.column_stack([sig[s] for s in system.outputs]))

    def row(U: np.ndarray, Y: np.ndarray, k: int) -> np.ndarray:
        return np.concatenate([U[k - 1], U[k - 2], Y[k - 1], Y[k - 2], [1.0]])

    U, Y = columns(train)
    theta = np.linalg.lstsq(np.array([row(U, Y, k) for k in range(2, len(U))]), Y[2:],
                            rcond=None)[0]
    U, Y = columns(test)
    Ys = Y.copy()
    for k in range(2, len(U)):
        Ys[k] = row(U, Ys, k) @ theta
    return float(np.min(100 * (1 - np.linalg.norm(Y - Ys, axis=0)
                               / np.linalg.norm(Y - Y.mean(axis=0), axis=0))))


def test_lags_one_and_two_describe_the_linear_two_masses_exactly() -> None:
    assert _arx22_free_run_fit("two_mass_linear") > 99.9
    assert _arx22_free_run_fit("two_mass_backlash") < 90.0  # the backlash and hardening bend it


def test_ph_stays_on_the_titration_curve_and_waits_out_the_dead_time(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    system = SYSTEMS["ph_deadtime"]
    assert system.input_delay == 6
    _, Y = system.simulate(np.random.default_rng(0), 400)
    assert 2.0 < Y.min() < 5.0 and 9.0 < Y.max() < 12.5  # crosses neutrality both ways
    # a pump step at sample j first shows in the pH at sample j + input_delay + 1
    monkeypatch.setattr(systems_more, "_phase_multisine", lambda rng, n, band, rms: np.zeros(n))
    runs = []
    for high in (3.0, 5.0):
        monkeypatch.setattr(systems_more, "_held_levels", lambda rng, n, hold, lo, hi, h=high:
                            np.where(np.arange(n) < n - 100, 3.0, h))
        runs.append(system.simulate(np.random.default_rng(0), 400))
    (_, y_flat), (u_step, y_step) = runs
    j = int(np.flatnonzero(np.diff(u_step[:, 0]))[0]) + 1
    assert int(np.flatnonzero(y_step[:, 0] != y_flat[:, 0])[0]) == j + system.input_delay + 1
