"""The closed-loop check of a trained plant model (no reference plant needed)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.closedloop.envelope import DENSE_GRID
from ebs_surrogate.closedloop.model_check import (
    HOLD_FRACTION,
    PRESSURE_FLOOR,
    closed_loop_check,
    hold_scenarios,
)
from ebs_surrogate.closedloop.scenarios import known_scenarios
from ebs_surrogate.data import Dataset, write_csv
from ebs_surrogate.runtime import canfis, narx

from .models import ACT_IN, ACT_OUT, ALPHA, GAIN, STIFF, TS, paper_model, servo_plant_model

#: The shipped scenarios, the dense envelope grid's cells and the two held steps.
RUNS = len(known_scenarios()) + len(DENSE_GRID.scenarios()) + 2


def test_a_physical_model_passes_the_closed_loop_check():
    rep = closed_loop_check(servo_plant_model(0.0))
    assert rep["runs"] == RUNS == 118 and rep["verdicts"] == []
    assert rep["below_floor"] == [] and rep["at_bound"] == [] and rep["stalled"] == []
    assert rep["dipped"] == [] and rep["sagged"] == []
    assert -1e-9 < rep["lowest_pressure"] < 1.0


def test_a_model_below_the_physical_floor_is_reported():
    rep = closed_loop_check(servo_plant_model(-30.0))
    assert rep["lowest_pressure"] == pytest.approx(-30.0)
    assert len(rep["below_floor"]) == rep["runs"]
    assert f"fell below {PRESSURE_FLOOR:g} bar" in rep["verdicts"][0]
    # 30 bar short of its data at rest, it also stops short of the top step and of the held one
    assert rep["stalled"] == ["step_160_to_190: 160 -> 190 bar, at most 177.6 bar",
                              "held_109.1_to_218.2: 109.1 -> 218.2 bar, at most 198.2 bar"]


def test_a_model_held_at_its_guard_bound_runs_away():
    # Trained pressures up to 20 bar only: a 100 bar demand drives the output into its bound.
    rep = closed_loop_check(servo_plant_model(0.0, p_upper=20.0))
    assert "step_100bar" in rep["at_bound"] and rep["guarded_runs"] > 0
    assert any("RUNS AWAY" in v for v in rep["verdicts"])


def test_a_model_that_cannot_reach_a_pressure_its_data_reach_stalls():
    # Trained pressures up to 225 bar, but held at 60 bar: every step above 66 bar stops short.
    model = dataclasses.replace(servo_plant_model(0.0), output_limits=(
        np.array([-np.inf, -np.inf]), np.array([60.0, np.inf])))
    rep = closed_loop_check(model)
    assert "step_100bar: 0 -> 100 bar, at most 60.0 bar" in rep["stalled"]
    assert not any(s.startswith(("step_small", "step_0_to_10:")) for s in rep["stalled"])
    assert len(rep["verdicts"]) == 1 and "STALLS" in rep["verdicts"][0]
    assert rep["at_bound"] == [] and rep["below_floor"] == []
    # the same demands above what the training data reach are no stall: nothing says it can
    high = dataclasses.replace(model, output_upper=np.array([60.0, 15.0]))
    assert closed_loop_check(high)["stalled"] == []


def test_a_model_whose_pressure_falls_during_an_apply_dips():
    # p(k) = STIFF V(k-1) - 20 e(k-1): a command that runs ahead of the volume lowers the
    # pressure (no brake circuit does that); floored at 0 bar so that nothing else is found.
    model = servo_plant_model(0.0)
    cons = np.array(model.params.consequents)
    cons[0, 0, 0], cons[0, 1, 0] = -20.0, STIFF + 20.0 * GAIN
    model = dataclasses.replace(
        model, params=dataclasses.replace(model.params, consequents=cons),
        output_limits=(np.array([0.0, -np.inf]), np.array([np.inf, np.inf])))
    rep = closed_loop_check(model)
    assert rep["dipped"][0] == "step_20_to_110: 20 -> 110 bar, fell by 49.1 bar"
    assert len(rep["verdicts"]) == 1 and "FALLS DURING AN APPLY" in rep["verdicts"][0]
    assert rep["stalled"] == [] and rep["below_floor"] == [] and rep["at_bound"] == []


def test_held_steps_go_to_the_top_of_the_data():
    a, b = hold_scenarios(200.0)
    assert (a.reference["initial"], b.reference["initial"]) == (0.0, 97.0)
    assert a.reference["final"] == b.reference["final"] == HOLD_FRACTION * 200.0
    assert a.duration - a.reference["t_step"] == pytest.approx(3.0)
    assert hold_scenarios(float("inf")) == [] and hold_scenarios(5.0) == []


def _leaky_model(leak: float) -> narx.NarxModel:
    """p(k) = (1 - leak) p(k-1) + STIFF (V(k-1) - V(k-2)): at a held volume the pressure decays,
    so holding it needs a volume that keeps growing, and the data end at 9 cm3 (270 bar)."""
    st = narx.NarxStructure(ACT_IN, ACT_OUT, (
        narx.Term("plunger_cmd", 1), narx.Term("actuator_volume", 1),
        narx.Term("actuator_volume", 2), narx.Term("actuator_pressure", 1)))
    cons = np.array([[[0.0, ALPHA / GAIN], [STIFF, 1.0 - ALPHA], [-STIFF, 0.0],
                      [1.0 - leak, 0.0], [0.0, 0.0]]])
    params = canfis.CanfisParams((1, 1, 1, 1), tuple(np.zeros(1) for _ in range(4)),
                                 tuple(np.log([40.0]) for _ in range(4)), cons)
    return narx.NarxModel("plant", st, params, TS, np.array([-40.0, -1.0, -1.0, -5.0]),
                          np.array([40.0, 9.0, 9.0, 225.0]), np.array([0.0, 0.0]),
                          output_lower=np.array([-5.0, -1.0]),
                          output_upper=np.array([225.0, 9.0]))


def test_a_model_that_does_not_hold_a_held_demand_is_reported():
    assert closed_loop_check(_leaky_model(0.0))["verdicts"] == []
    rep = closed_loop_check(_leaky_model(3e-4))
    # The volume reaches the top of its data about 0.8 s into the 218 bar hold; from there the
    # pressure decays while the controller holds the demand.
    assert rep["sagged"] and rep["sagged"][0].startswith("held_0_to_218.2: 0 -> 218.2 bar, fell to")
    assert any("does NOT HOLD a held demand" in v for v in rep["verdicts"])


def test_a_model_without_the_plant_interface_or_units_is_skipped():
    assert "skipped" in closed_loop_check(paper_model())
    kpa = servo_plant_model(0.0)
    kpa.units["actuator_pressure"] = "kPa"
    assert "kPa" in closed_loop_check(kpa)["skipped"]


def _offset_plant_data(n: int = 20000) -> Dataset:
    """Records of the offset plant above, driven by random plunger command steps."""
    rng = np.random.default_rng(3)
    cmd = np.repeat(rng.uniform(0.0, 20.0, n // 400 + 1), 400)[:n]
    v = np.zeros(n)
    for k in range(1, n):
        v[k] = v[k - 1] + ALPHA * (cmd[k - 1] / GAIN - v[k - 1])
    p = STIFF * np.concatenate([[0.0], v[:-1]]) - 30.0
    return Dataset(np.arange(n) * 1e-3, {"plunger_cmd": cmd, "actuator_pressure": p,
                                         "actuator_volume": v},
                   {"plunger_cmd": "mm", "actuator_pressure": "bar", "actuator_volume": "cm3"},
                   name="offset.csv")


@pytest.mark.slow
def test_train_reports_a_plant_model_that_leaves_the_physical_range(tmp_path: Path, capsys):
    write_csv(_offset_plant_data(), tmp_path / "offset.csv")
    args = ["train", "--data", str(tmp_path / "offset.csv"), "--inputs", "plunger_cmd",
            "--outputs", "actuator_pressure,actuator_volume", "--output-lags", "1",
            "--mfs", "1", "--out", str(tmp_path / "m.json")]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert f"closed loop (nominal controller, {RUNS} runs around the model)" in out
    assert "WARNING: in closed loop with the nominal boost controller" in out
    doc = json.loads((tmp_path / "m.json").read_text())
    check = doc["metrics"]["closed_loop_check"]
    assert check["lowest_pressure"] < -25.0 and check["verdicts"][0] in doc["metrics"]["verdicts"]
    # A property of the model, not of a record: evaluate repeats it on any data.
    assert doc["metrics"]["model_verdicts"] == check["verdicts"]
    assert main(["evaluate", str(tmp_path / "m.json"), str(tmp_path / "offset.csv")]) == 0
    assert f"WARNING: {check['verdicts'][0]}" in capsys.readouterr().out
    assert main([*args, "--strict"]) == 1
