"""Tests of the closed-loop harness, the FMU plant and the closed-loop job."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from ebs_surrogate.closedloop.controllers import nominal_controller
from ebs_surrogate.closedloop.harness import FmuPlant, PhysicsPlant, PlantStepError, run_closed_loop
from ebs_surrogate.closedloop.job import compare_baseline, evaluate, run_closed_loop_job
from ebs_surrogate.closedloop.scenarios import known_scenarios, load_scenario
from ebs_surrogate.errors import DataError, FmuError, ScenarioError

from .slaves import build_fmu

BASELINES = (Path(__file__).resolve().parents[1] / "ebs_surrogate" / "closedloop"
             / "builtin_baselines")

SLAVE = '''
from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Real


class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, step_size={step})
        self.{inp} = 0.0
        self.actuator_pressure = 0.0
        self.actuator_volume = 0.0
        self.register_variable(Real("{inp}", causality=Fmi2Causality.input))
        self.register_variable(Real("actuator_pressure", causality=Fmi2Causality.output))
        self.register_variable(Real("actuator_volume", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        if current_time >= {fail_at}:
            return False
        # first-order lag, 10 ms, 8 bar/mm
        a = step_size / 0.01
        self.actuator_pressure += a * (8.0 * self.{inp} - self.actuator_pressure)
        self.actuator_volume = 0.38 * self.{inp}
        return True
'''


def build_test_fmu(tmp_path: Path, cls: str, *, step: float = 0.001, fail_at: float = 1e9,
                   inp: str = "plunger_cmd") -> Path:
    """Tiny pythonfmu plant FMU (first-order lag); do_step returns False from ``fail_at`` on."""
    return build_fmu(SLAVE, tmp_path, cls=cls, step=step, fail_at=fail_at, inp=inp)


class FakePlant:
    """First-order lag plant that raises PlantStepError (Discard) after ``fail_after`` steps."""

    def __init__(self, fail_after: int | None = None) -> None:
        self.fail_after = fail_after

    def reset(self):
        self.p, self.k = 0.0, 0
        return 0.0, 0.0

    def step(self, u):
        self.k += 1
        if self.fail_after is not None and self.k > self.fail_after:
            raise PlantStepError("fmi2DoStep failed with status 2 (discard).", status=2)
        self.p += 0.1 * (8.0 * u - self.p)
        return self.p, 0.38 * u


def test_step_100bar_meets_limits_in_process():
    sc = load_scenario("step_100bar")
    res = run_closed_loop(nominal_controller(), PhysicsPlant(), sc, seed=0)
    report = evaluate(res, sc)
    assert res.ok and res.n_samples == sc.n_samples
    assert report["passed"], report["limits"]
    assert report["metrics"]["t90"] <= 0.150 and report["metrics"]["overshoot"] <= 5.0


def test_discard_stops_run_with_partial_result():
    sc = load_scenario("step_100bar")
    res = run_closed_loop(nominal_controller(), FakePlant(fail_after=100), sc)
    assert not res.ok and res.n_samples == 101
    assert res.statuses[-1] == 2 and np.all(res.statuses[:-1] == 0)
    assert "discard" in res.message and "t = 0.100 s" in res.message
    report = evaluate(res, sc)
    assert not report["passed"]


def test_measurement_delay_and_seeded_noise():
    sc = dataclasses.replace(load_scenario("step_small"), delay_samples=3, noise_rms=0.0)
    res = run_closed_loop(nominal_controller(), FakePlant(), sc)
    np.testing.assert_array_equal(res.measured[3:], res.pressure[:-3])
    sc = dataclasses.replace(sc, delay_samples=0, noise_rms=0.3)
    a = run_closed_loop(nominal_controller(), FakePlant(), sc, seed=1)
    b = run_closed_loop(nominal_controller(), FakePlant(), sc, seed=1)
    np.testing.assert_array_equal(a.measured, b.measured)
    assert np.std(a.measured - a.pressure) == pytest.approx(0.3, rel=0.1)


def test_sample_time_mismatch_is_refused():
    sc = dataclasses.replace(load_scenario("step_small"), sample_time=0.002)
    with pytest.raises(ScenarioError, match="sample_time 0.002 s but the controller runs at 0.001"):
        run_closed_loop(nominal_controller(), FakePlant(), sc)


@pytest.mark.slow
def test_job_through_physics_fmu(physics_fmu, tmp_path):
    run = run_closed_loop_job(str(physics_fmu), "step_100bar", tmp_path / "out")
    assert run.exit_code == 0 and run.passed and run.out_dir == tmp_path / "out"
    doc = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert doc["passed"] and doc["limits"]["t90"]["pass"]
    header = (tmp_path / "out" / "result.csv").read_text().splitlines()[0]
    assert header == "time,reference,plunger_cmd,actuator_pressure,actuator_volume"
    assert (tmp_path / "out" / "response.png").stat().st_size > 1000
    # same numbers in process and through the FMU
    sc = load_scenario("step_100bar")
    res = run_closed_loop(nominal_controller(), PhysicsPlant(), sc)
    assert doc["metrics"]["t90"] == pytest.approx(evaluate(res, sc)["metrics"]["t90"])


@pytest.mark.slow
@pytest.mark.parametrize("scenario", known_scenarios())
def test_regression_suite_against_baselines(physics_fmu, tmp_path, scenario):
    """Nominal controller reproduces the baselines; the detuned one is caught (exit 1)."""
    run = run_closed_loop_job(str(physics_fmu), scenario, tmp_path / "n", baseline=True)
    assert run.exit_code == 0, run.failures()
    assert run.document["baseline"]["file"] == str(BASELINES / f"{scenario}.json")
    run = run_closed_loop_job(str(physics_fmu), scenario, tmp_path / "d", controller="detuned",
                              baseline=BASELINES)
    assert run.exit_code == 1 and run.failures()
    doc = json.loads((tmp_path / "d" / "metrics.json").read_text())
    assert not doc["passed"] and not doc["baseline"]["passed"]


@pytest.mark.slow
def test_update_baseline_round_trip(physics_fmu, tmp_path):
    base = tmp_path / "baselines"
    base.mkdir()
    assert run_closed_loop_job(str(physics_fmu), "step_small", tmp_path / "o", baseline=base,
                               update_baseline=True).exit_code == 0
    doc = json.loads((base / "step_small.json").read_text())
    assert doc["tolerances"]["t90"]["abs"] > 0
    doc["metrics"]["t90"] += 0.05  # the user's override directory wins over the shipped file
    (base / "step_small.json").write_text(json.dumps(doc))
    run = run_closed_loop_job(str(physics_fmu), "step_small", tmp_path / "o", baseline=base)
    assert run.exit_code == 1 and run.document["baseline"]["file"] == str(base / "step_small.json")
    assert any(line.startswith("baseline t90 = ") for line in run.failures())
    with pytest.raises(DataError, match="shipped baselines are read-only"):
        run_closed_loop_job(str(physics_fmu), "step_small", tmp_path / "o", baseline=True,
                            update_baseline=True)


def test_compare_baseline_tolerances():
    base = {"metrics": {"t90": 0.1, "overshoot": None},
            "tolerances": {"t90": {"rel": 0.05, "abs": 0.0}}}
    assert compare_baseline({"t90": 0.104, "overshoot": None}, base)["passed"]
    out = compare_baseline({"t90": 0.106, "overshoot": 1.0}, base)
    assert not out["checks"]["t90"]["pass"] and not out["checks"]["overshoot"]["pass"]
    with pytest.raises(DataError, match="no `metrics`"):
        compare_baseline({}, {})


@pytest.mark.slow
def test_job_bad_inputs(physics_fmu, tmp_path):
    with pytest.raises(FmuError, match="FMU not found"):
        run_closed_loop_job(str(tmp_path / "none.fmu"), "step_small", tmp_path)
    with pytest.raises(ScenarioError, match="unknown controller"):
        run_closed_loop_job(str(physics_fmu), "step_small", tmp_path, controller="pid9")
    with pytest.raises(ScenarioError, match="unknown scenario"):
        run_closed_loop_job(str(physics_fmu), "nope", tmp_path)
    with pytest.raises(DataError, match="update_baseline needs a baseline"):
        run_closed_loop_job(str(physics_fmu), "step_small", tmp_path, update_baseline=True)
    own = tmp_path / "my_step.toml"
    own.write_text((BASELINES.parent / "builtin_scenarios" / "step_small.toml").read_text())
    with pytest.raises(DataError, match="no baseline for scenario `my_step`"):
        run_closed_loop_job(str(physics_fmu), str(own), tmp_path, baseline=tmp_path)
    with pytest.raises(DataError, match="no shipped baseline for scenario `my_step`"):
        run_closed_loop_job(str(physics_fmu), str(own), tmp_path, baseline=True)


@pytest.mark.slow
def test_fmu_discard_stops_run_cleanly(tmp_path):
    fmu = build_test_fmu(tmp_path, "DiscardPlant", fail_at=0.1)
    sc = load_scenario("step_100bar")
    with FmuPlant(fmu, sample_time=sc.sample_time) as plant:
        res = run_closed_loop(nominal_controller(), plant, sc)
    assert not res.ok and res.n_samples == 101
    assert res.statuses[-1] in (2, 3)
    assert "plant step at t = 0.100 s failed" in res.message
    run = run_closed_loop_job(str(fmu), "step_100bar", tmp_path / "out")
    assert run.exit_code == 1
    doc = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert not doc["completed"]
    assert len((tmp_path / "out" / "result.csv").read_text().splitlines()) == 102


@pytest.mark.slow
def test_fmu_variable_and_step_size_checks(tmp_path):
    wrong = build_test_fmu(tmp_path, "WrongNames", inp="motor_cmd")
    with pytest.raises(FmuError, match="missing input `plunger_cmd`"):
        FmuPlant(wrong)
    coarse = build_test_fmu(tmp_path, "CoarsePlant", step=0.002)
    with pytest.raises(FmuError, match="stepSize 0.002 s, which does not divide .* 0.001 s"):
        FmuPlant(coarse, sample_time=0.001)
    with FmuPlant(coarse, sample_time=0.004) as plant:  # whole multiple: two doSteps per sample
        assert plant.substeps == 2
        plant.reset()
        p, _ = plant.step(1.0)
        assert 0.0 < p < 8.0
