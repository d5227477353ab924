"""The fidelity envelope: identical plants meet every target, a different plant misses them."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.closedloop.fidelity import FULL_GRID, EnvelopeGrid, run_fidelity
from ebs_surrogate.closedloop.fidelity_job import target_lines
from ebs_surrogate.plant import PlantParams

SMALL = EnvelopeGrid(step_from=(0.0, 50.0), step_to=(30.0, 100.0), ramp_rates=(1000.0,))


@pytest.fixture(scope="module")
def slow_fmu(tmp_path_factory) -> Path:
    """The physics plant with a weaker motor current limit: slower on large applies."""
    from ebs_surrogate.fmu.export import export_physics_fmu

    params = dataclasses.replace(PlantParams(), i_max_A=50.0)
    return Path(export_physics_fmu(tmp_path_factory.mktemp("slow") / "slow.fmu",
                                   params=params, validate=False))


def test_full_grid_is_the_issue_grid():
    cells = FULL_GRID.step_cells()
    assert len(cells) == 29 and (100.0, 100.0) not in cells
    assert sum(b < a for a, b in cells) == 11  # releases
    kinds = [d["type"] for d, _ in FULL_GRID.scenarios()]
    assert kinds.count("ramp_apply") == kinds.count("ramp_release") == 4
    desc, sc = FULL_GRID.scenarios()[6]  # 20 -> 10: a release from a held level
    assert desc["cell"] == "release_20_to_10"
    ref = sc.reference_signal()
    assert ref[0] == 20.0 and ref[-1] == 10.0 and sc.eval_start == FULL_GRID.hold
    # and two steps to the top of the range, held 3 s (scored apart from the cells)
    a, b = FULL_GRID.held_scenarios()
    assert (a.name, b.name) == ("held_0_to_200", "held_100_to_200")
    assert b.reference_signal()[0] == 100.0 and b.reference_signal()[-1] == 200.0
    assert b.duration - b.reference["t_step"] == pytest.approx(3.0)
    from ebs_surrogate.closedloop.envelope import GRIDS
    assert GRIDS["none"].held_scenarios() == [] and len(GRIDS["coarse"].held_scenarios()) == 2


def test_dense_grid_steps_from_every_level_to_every_other():
    from ebs_surrogate.closedloop.envelope import DENSE_GRID, GRIDS

    cells = DENSE_GRID.step_cells()
    assert len(cells) == 100 == len(set(cells)) and GRIDS["dense"] is DENSE_GRID
    assert {a for a, _ in cells} == set(range(0, 181, 20))
    assert {b for _, b in cells} == set(range(10, 191, 20))
    assert sum(b < a for a, b in cells) == 45  # releases


@pytest.mark.parametrize(("ref", "sur", "misses"), [
    ({"t90": None, "overshoot": 0.0}, {"t90": None, "overshoot": 1.0}, []),
    ({"t90": 0.1, "overshoot": 0.0}, {"t90": None, "overshoot": 1.0}, ["t90"]),
    ({"t90": None, "overshoot": 0.0}, {"t90": 0.1, "overshoot": 1.0}, ["t90"]),
    ({"t90": 0.1, "overshoot": 0.0}, {"t90": 0.12, "overshoot": 3.0}, ["t90", "overshoot"]),
    ({"t90": 0.1, "overshoot": None}, {"t90": 0.105, "overshoot": None}, []),
])
def test_a_cell_agrees_where_neither_plant_has_the_metric(ref, sur, misses):
    """The scenarios' rule: a metric neither plant reaches (a controller too slow for 90 % in
    the scoring window) agrees; one that only one plant has misses."""
    from ebs_surrogate.closedloop.envelope import cell_misses

    t90 = (100 * (sur["t90"] - ref["t90"]) / ref["t90"]
           if ref["t90"] is not None and sur["t90"] is not None else None)
    ovs = (sur["overshoot"] - ref["overshoot"]
           if ref["overshoot"] is not None and sur["overshoot"] is not None else None)
    cell = {"reference": ref, "surrogate": sur, "t90_error_pct": t90, "overshoot_error_pp": ovs}
    assert cell_misses(cell) == misses


def test_a_demand_above_the_surrogates_data_is_named(fmus, physics_fmu, tmp_path):
    """A 295-bar pedal apply on a model trained to 196 bar: the surrogate stalled below the
    demand with its regressors inside their range, and nothing said it was outside its data."""
    from ebs_surrogate.closedloop.fidelity import surrogate_data_top
    from ebs_surrogate.closedloop.scenarios import load_scenario
    from ebs_surrogate.closedloop.surrogate_file import beyond_data

    model = fmus["actuator"]["model"]
    top = surrogate_data_top(fmus["actuator"]["fmu"])
    assert top == float(model.output_upper[list(model.structure.outputs).index(
        "actuator_pressure")])
    assert surrogate_data_top(physics_fmu) is None  # not a model's FMU: nothing to compare
    below = tmp_path / "below.toml"
    below.write_text(f"""duration = 0.2
sample_time = 0.001
[reference]
kind = "step"
initial = 0.0
final = {top - 1.0}
t_step = 0.05
""")
    above = tmp_path / "above.toml"
    above.write_text(below.read_text().replace(f"final = {top - 1.0}", f"final = {top + 1.0}"))
    assert not beyond_data(load_scenario(below), top)
    assert beyond_data(load_scenario(above), top)
    assert not beyond_data(load_scenario(above), None)


def test_identical_plants_meet_every_target(physics_fmu):
    run = run_fidelity(physics_fmu, reference="physics", scenarios=["step_small"], grid=SMALL)
    doc = run.doc
    assert run.passed and doc["summary"]["step_cells"] == 4
    assert doc["summary"]["step_cells_within_fraction"] == 1.0
    for cell in doc["grid"].values():
        assert cell["rms_difference"] == pytest.approx(0.0, abs=1e-9)
        if cell["within"] is not None:
            assert cell["t90_error_pct"] == 0.0 and cell["overshoot_error_pp"] == 0.0
    assert not doc["scenarios"]["step_small"]["limits_failed_by_surrogate_only"]
    assert doc["summary"]["surrogate_extrapolated_runs"] == []  # a physics FMU never does
    assert doc["summary"]["held"] == doc["summary"]["held_passed"] == 2
    assert doc["targets"]["held"] == {"value": 2, "target": 2, "pass": True}
    # "N of M runs" counts the held steps among the runs: 1 scenario, 6 cells, 2 held steps
    from ebs_surrogate.closedloop.fidelity_job import _runs_of
    assert len(doc["grid"]) == 6 and _runs_of(["step_small"], doc["summary"]) == "1 of 9"


def test_fidelity_lists_the_runs_where_the_surrogate_extrapolated(fmus):
    from ebs_surrogate.closedloop.fidelity_job import target_lines

    # The random actuator model was "trained" on pressures of -2 to 2 bar: every run leaves it.
    run = run_fidelity(fmus["actuator"]["fmu"], reference="physics", scenarios=["step_small"],
                       grid=EnvelopeGrid(step_from=(0.0,), step_to=(30.0,), ramp_rates=(),
                                         held_from=()))
    doc = run.doc
    assert doc["scenarios"]["step_small"]["surrogate_extrapolated"] is True
    assert doc["grid"]["step_0_to_30"]["surrogate_extrapolated"] is True
    assert doc["summary"]["surrogate_extrapolated_runs"] == ["step_small", "step_0_to_30"]
    assert target_lines(doc)[-1].startswith(
        "the surrogate extrapolated (left its training range) in 2 of 2 runs: step_small, "
        "step_0_to_30;")


def test_slower_plant_misses_the_grid(slow_fmu, tmp_path):
    from ebs_surrogate.closedloop.fidelity_job import write_fidelity

    run = run_fidelity(slow_fmu, reference="physics", scenarios=[], grid=SMALL)
    doc = run.doc
    assert not run.passed and not doc["targets"]["cells_within_fraction"]["pass"]
    slow = doc["grid"]["step_0_to_100"]
    assert slow["t90_error_pct"] > 10.0 and slow["within"] is False
    # The report names the cell and the bound it misses, by what.
    [outside] = [line for line in target_lines(doc) if line.startswith("cells outside: ")]
    assert f"step_0_to_100 (t90 {slow['t90_error_pct']:+.1f} %" in outside
    assert doc["grid"]["ramp_apply_1000"]["rms_difference"] > 0.5
    # The weaker motor is slower to the top of the range too, and the held steps say so.
    assert not doc["targets"]["held"]["pass"]
    assert not doc["held"]["held_0_to_200"]["fidelity"]["t90"]["pass"]
    assert any(line.startswith("held steps (3 s at the top of the range) meeting every "
                               "scenario target: ") and "MISSED" in line
               for line in target_lines(doc))
    figures = write_fidelity(run, tmp_path)
    assert set(figures) == {"envelope_steps", "envelope_ramps", "held_0_to_200",
                            "held_100_to_200"}
    for name in ("fidelity.json", "fidelity.md", "envelope_steps.png", "envelope_ramps.png",
                 "fidelity_held_0_to_200.png"):
        assert (tmp_path / name).is_file(), name
    table = (tmp_path / "fidelity.md").read_text()
    assert "| step_0_to_100 |" in table and "**no**" in table
    assert "## Held steps" in table and "| held_0_to_200 |" in table


def test_cli_exit_1_when_a_scenario_target_is_missed(slow_fmu, physics_fmu, tmp_path, capsys):
    out = tmp_path / "fid"
    code = main(["fidelity", "--plant", str(slow_fmu), "--reference", str(physics_fmu),
                 "--scenario", "step_100bar", "--grid", "none", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 1 and "scenarios meeting every target: 0 of 1 (target: all) -- MISSED" in printed
    doc = json.loads((out / "fidelity.json").read_text())
    assert not doc["scenarios"]["step_100bar"]["fidelity"]["t90"]["pass"]
    assert (out / "fidelity_step_100bar.png").is_file() and (out / "fidelity.md").is_file()


def test_a_limit_only_the_surrogate_passes_is_a_miss(slow_fmu, physics_fmu, tmp_path):
    """The reference (the slow plant) fails a settling-time limit that the surrogate passes:
    the surrogate would let the controller pass where the plant fails.  That scenario met every
    target (only a limit that the surrogate alone fails counted)."""
    from ebs_surrogate.closedloop.fidelity_job import scenario_rows
    from ebs_surrogate.closedloop.scenarios import scenario_dir

    text = (scenario_dir() / "step_small.toml").read_text()
    assert "settling_time = { max = 0.200 }" in text
    edge = tmp_path / "edge.toml"
    edge.write_text(text.replace("settling_time = { max = 0.200 }",
                                 "settling_time = { max = 0.135 }"))
    doc = run_fidelity(physics_fmu, reference=slow_fmu, scenarios=[str(edge)],
                       grid=EnvelopeGrid(step_from=(), step_to=(), ramp_rates=())).doc
    sc = doc["scenarios"]["edge"]
    ref, sur = (sc[k]["metrics"]["settling_time"] for k in ("reference", "surrogate"))
    assert sur < 0.135 < ref  # 0.127 s and 0.143 s
    assert all(c["pass"] for c in sc["fidelity"].values())
    assert list(sc["limits_passed_by_surrogate_only"]) == ["settling_time"]
    assert not sc["limits_failed_by_surrogate_only"]
    assert not sc["passed"] and not doc["passed"]
    assert scenario_rows(doc)[0][-2:] == ["yes ✗ (settling_time)", "**no**"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--plant", "missing.fmu"], "--plant missing.fmu: FMU not found"),
        (["--reference", "nope.fmu"], "--reference nope.fmu: FMU not found"),
        (["--controller", "bogus"], "--controller bogus: unknown controller; give one of "
                                    "nominal, detuned, a CONTROLLER.fmu, a CONTROLLER.toml or "
                                    "module:function"),
        (["--controller", "ctrl.fmu"], "--controller ctrl.fmu: FMU not found"),
        (["--controller", "nominal", "--controller-map", "ref=a"],
         "--controller-map: only applies to a controller FMU"),
        (["--scenario", "no_such"], "unknown scenario `no_such`"),
    ],
)
def test_bad_input_exits_2_and_writes_nothing(physics_fmu, tmp_path, capsys, args, message):
    out = tmp_path / "never"
    argv = ["fidelity", "--plant", str(physics_fmu), "--out", str(out), "--grid", "none"]
    code = main(argv + args)
    err = capsys.readouterr().err
    assert code == 2 and message in err and err.count("\n") == 1
    assert not out.exists()
