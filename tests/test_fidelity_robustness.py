"""``ebs-surrogate fidelity`` on odd and bad input: one line and exit 2 before anything is written,
no result lost or left over from an earlier run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ebs_surrogate.cli import main

from .slaves import build_fmu
from .test_closed_loop_robustness import BUG, RAISING_PLANT, _cli


def _fidelity(plant: Path, out: Path, *args: str) -> list[str]:
    return ["fidelity", "--plant", str(plant), "--out", str(out), "--grid", "none", *args]


def test_negative_seed_exits_2_naming_the_option(physics_fmu, tmp_path, capsys):
    out = tmp_path / "never"
    code = main(_fidelity(physics_fmu, out, "--scenario", "step_small", "--seed", "-1"))
    err = capsys.readouterr().err
    assert code == 2 and "--seed: must be a whole number >= 0, got -1" in err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert not out.exists()


def test_unusable_plant_fmu_exits_2_and_makes_no_folder(physics_fmu, tmp_path, capsys):
    """An FMU refused only when it is opened (not a zip file) is still input: no folder made."""
    fake = tmp_path / "fake.fmu"
    fake.write_text("not an FMU\n")
    for plant, ref in ((fake, "physics"), (physics_fmu, str(fake))):
        out = tmp_path / "never"
        code = main(_fidelity(plant, out, "--scenario", "step_small", "--reference", ref))
        err = capsys.readouterr().err
        assert code == 2 and "fake.fmu" in err and err.count("\n") == 1, err
        assert not out.exists()


def test_two_scenarios_of_one_name_are_refused(physics_fmu, tmp_path, capsys):
    """a/hold.toml and b/hold.toml would share one entry of fidelity.json: the first was lost."""
    text = ('duration = 0.3\nsample_time = 0.001\n[reference]\nkind = "table"\n'
            'time = [0.0, 0.1]\nvalue = [0.0, {v}]\n')
    for folder, v in (("a", 20.0), ("b", 80.0)):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "hold.toml").write_text(text.format(v=v))
    out = tmp_path / "never"
    code = main(_fidelity(physics_fmu, out, "--scenario", str(tmp_path / "a" / "hold.toml"),
                          "--scenario", str(tmp_path / "b" / "hold.toml")))
    err = capsys.readouterr().err
    assert code == 2 and "two scenarios are named `hold`" in err and err.count("\n") == 1, err
    assert not out.exists()


@pytest.fixture(scope="module")
def dying_plant(tmp_path_factory) -> Path:
    """A plant FMU that raises in do_step from 0.1 s on: pythonfmu answers fmi2Fatal."""
    return build_fmu(RAISING_PLANT, tmp_path_factory.mktemp("dying"), cls="LagDie",
                     volume="0.38 * self.plunger_cmd", **BUG)


@pytest.mark.slow
@pytest.mark.parametrize("dead", ["surrogate", "reference"])
def test_fmi2fatal_plant_is_a_result_not_bad_input(dying_plant, physics_fmu, tmp_path, dead):
    """An FMU that dies in the first scenario: the later runs are not run (FMI 2.0 allows no
    call of it, not even a reset) but reported; the files are written and the exit code is 1.
    It was exit 2 (`returned fmi2Fatal earlier: it cannot be re-initialised`), nothing written."""
    plant, ref = ((dying_plant, "physics") if dead == "surrogate"
                  else (physics_fmu, str(dying_plant)))
    out = tmp_path / "fid"
    proc = _cli(tmp_path, *_fidelity(plant, out, "--reference", ref, "--scenario", "step_100bar",
                                     "--scenario", "step_small"))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    reason = f"not run: the {dead} plant FMU returned fmi2Fatal in `step_100bar`"
    assert (f"runs completed: NOT all (2 of 2 did not: step_100bar, step_small; {reason})"
            in proc.stdout)
    doc = json.loads((out / "fidelity.json").read_text())
    assert doc["summary"]["incomplete_runs"] == ["step_100bar", "step_small"]
    assert doc["summary"]["stopped"] == reason and not doc["passed"]
    assert not doc["scenarios"]["step_small"][f"{dead}_completed"]
    assert (out / "fidelity.md").is_file() and (out / "fidelity_step_small.png").is_file()


def _earlier_run(out: Path) -> None:
    """The files of an earlier run in ``out`` (all scenarios and a grid), and two of the user's."""
    out.mkdir()
    figures = {"step_100bar": "fidelity_step_100bar.png", "envelope_steps": "envelope_steps.png"}
    for name in [*figures.values(), "fidelity_mine.png", "notes.txt", "fidelity.md"]:
        (out / name).write_text("earlier\n")
    (out / "fidelity.json").write_text(json.dumps({"passed": True, "figures": figures}))


def test_a_new_run_leaves_no_file_of_an_earlier_one(physics_fmu, tmp_path, capsys):
    """A heat map and an overlay of an earlier run stayed beside the new fidelity.json (which
    has no grid and one scenario); the user's own files stay."""
    out = tmp_path / "fid"
    _earlier_run(out)
    assert main(_fidelity(physics_fmu, out, "--scenario", "step_small")) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "fidelity.json", "fidelity.md", "fidelity_mine.png", "fidelity_step_small.png",
        "notes.txt"]
    assert json.loads((out / "fidelity.json").read_text())["figures"] == {
        "step_small": "fidelity_step_small.png"}


def test_a_run_that_breaks_off_leaves_no_verdict_of_an_earlier_one(physics_fmu, tmp_path,
                                                                   monkeypatch):
    import ebs_surrogate.closedloop.fidelity as fidelity

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    out = tmp_path / "fid"
    _earlier_run(out)
    monkeypatch.setattr(fidelity, "_run_pair", interrupted)  # Ctrl-C in the first run
    assert main(_fidelity(physics_fmu, out, "--scenario", "step_small")) == 130
    assert sorted(p.name for p in out.iterdir()) == ["fidelity_mine.png", "notes.txt"]


def test_bad_input_keeps_the_earlier_run(physics_fmu, tmp_path):
    """Also an FMU refused only when it is opened: the earlier run's files were removed first."""
    out = tmp_path / "fid"
    _earlier_run(out)
    before = {p.name: p.read_text() for p in out.iterdir()}
    fake = tmp_path / "fake.fmu"
    fake.write_text("not an FMU\n")
    assert main(_fidelity(physics_fmu, out, "--scenario", "no_such")) == 2
    assert main(_fidelity(fake, out, "--scenario", "step_small")) == 2
    assert main(_fidelity(physics_fmu, out, "--scenario", "step_small", "--reference",
                          str(fake))) == 2
    assert {p.name: p.read_text() for p in out.iterdir()} == before


def test_cells_outside_say_when_a_run_did_not_complete():
    """A cell whose run stopped early showed "t90 – %, overshoot – points"; and the reference
    need not be the physics plant."""
    from ebs_surrogate.closedloop.fidelity_job import _missed_cells

    grid = {"step_0_to_10": {"cell": "step_0_to_10", "type": "step", "within": False,
                             "completed": True, "t90_error_pct": 12.5,
                             "overshoot_error_pp": 0.5},
            "step_0_to_60": {"cell": "step_0_to_60", "type": "step", "within": False,
                             "completed": False, "t90_error_pct": None,
                             "overshoot_error_pp": None}}
    assert _missed_cells({"grid": grid}) == [
        "cells outside: step_0_to_10 (t90 +12.5 %), step_0_to_60 (run not completed) "
        "(surrogate minus reference)"]


def test_heat_maps_of_runs_that_all_stopped_early_warn_nothing():
    """Every cell without a value (all runs stopped): numpy's "All-NaN slice" warnings went to
    stderr under the command's output."""
    import warnings

    from ebs_surrogate.reporting.envelope_plots import plot_envelope_maps, plot_ramp_maps

    empty = {"t90_error_pct": None, "overshoot_error_pp": None, "rms_difference": None,
             "surrogate": {"min_pressure_after": None}, "within": False, "completed": False}
    doc = {"grid": {"step_0_to_10": {"type": "step", "from": 0.0, "to": 10.0, **empty},
                    "ramp_apply_300": {"type": "ramp_apply", "rate": 300.0, **empty}}}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert plot_envelope_maps(doc) is not None and plot_ramp_maps(doc) is not None


def test_a_scenario_at_another_sample_time_is_named(physics_fmu, tmp_path, capsys):
    """It was `scenarios use different sample times [0.001, 0.002]; run them apart`."""
    odd = tmp_path / "slow_dt.toml"
    odd.write_text('duration = 0.3\nsample_time = 0.002\n[reference]\nkind = "step"\n'
                   "initial = 0.0\nfinal = 50.0\nt_step = 0.05\n")
    out = tmp_path / "never"
    for grid, first in (("coarse", "the envelope grid"), ("none", "scenario `step_small`")):
        argv = ["fidelity", "--plant", str(physics_fmu), "--out", str(out), "--grid", grid,
                "--scenario", "step_small", "--scenario", str(odd)]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert (f"scenario {odd}: `sample_time` 0.002 s differs from the 0.001 s of {first}"
                in err and err.count("\n") == 1), err
        assert not out.exists()


def test_a_write_that_breaks_off_leaves_no_half_report(physics_fmu, tmp_path, monkeypatch):
    """SIGTERM while fidelity.json was written left the overlays and fidelity.md without it."""
    import ebs_surrogate.closedloop.fidelity_job as job

    real = job.atomic_write_text

    def write(path, text):
        if Path(path).name == "fidelity.json":
            raise KeyboardInterrupt
        real(path, text)

    monkeypatch.setattr(job, "atomic_write_text", write)
    out = tmp_path / "fid"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n")
    assert main(_fidelity(physics_fmu, out, "--scenario", "step_small")) == 130
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_a_reference_that_is_the_surrogate_is_refused(physics_fmu, tmp_path, capsys):
    """`--reference` the surrogate's own file (or a copy of it): every target was met, exit 0,
    for a plant compared with itself."""
    copy = tmp_path / "copy.fmu"
    copy.write_bytes(physics_fmu.read_bytes())
    out = tmp_path / "fid"
    for ref in (physics_fmu, copy):
        assert main(_fidelity(physics_fmu, out, "--scenario", "step_small",
                              "--reference", str(ref))) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1
        assert f"--reference {ref}: is the surrogate FMU {physics_fmu} itself" in err
        assert not out.exists()


@pytest.fixture(scope="module")
def si_reference(tmp_path_factory):
    """The physics plant as a third-party FMU (x_cmd m, p_sys Pa, v_disp m3) and its plant file."""
    from .slaves import SI_PLANT, set_units

    d = tmp_path_factory.mktemp("si_ref")
    fmu = set_units(build_fmu(SI_PLANT, d, cls="SiRef"),
                    {"x_cmd": "m", "p_sys": "Pa", "v_disp": "m3"})
    toml = d / "reference.toml"
    toml.write_text(f'fmu = "{fmu.name}"\n[map]\nplunger_cmd = "x_cmd"\n'
                    'actuator_pressure = "p_sys"\nactuator_volume = "v_disp"\n')
    return toml


@pytest.mark.slow
def test_a_reference_fmu_of_other_names_and_units_through_a_plant_file(
        physics_fmu, si_reference, tmp_path, capsys):
    """README: the reference is "any plant FMU", but one of other variable names could not be
    used at all (no map: `missing input plunger_cmd`; a plant file: `cannot read the FMU: File
    is not a zip file`).  A plant file maps it as for closed-loop --plant; units are converted,
    so the SI physics plant gives the in-process physics plant's metrics."""
    out = tmp_path / "fid"
    assert main(_fidelity(physics_fmu, out, "--scenario", "step_100bar",
                          "--reference", str(si_reference))) == 0, capsys.readouterr().err
    doc = json.loads((out / "fidelity.json").read_text())
    assert doc["reference"] == str(si_reference)
    got = doc["scenarios"]["step_100bar"]["reference"]["metrics"]
    assert main(_fidelity(physics_fmu, tmp_path / "fid2", "--scenario", "step_100bar")) == 0
    want = json.loads((tmp_path / "fid2" / "fidelity.json").read_text())
    want = want["scenarios"]["step_100bar"]["reference"]["metrics"]
    for key in ("t90", "rise_time", "overshoot", "rms_error"):
        assert got[key] == pytest.approx(want[key], rel=1e-9, abs=1e-9), key
    capsys.readouterr()
    # a plant file that names a missing variable: one line naming --reference and the variable
    bad = si_reference.parent / "bad.toml"
    bad.write_text(f'fmu = "{si_reference.parent / "SiRef.fmu"}"\n[map]\nplunger_cmd = "nope"\n')
    assert main(_fidelity(physics_fmu, tmp_path / "fid3", "--reference", str(bad))) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"ebs-surrogate fidelity: error: "
                                                         f"--reference {bad}: fmu ")
    assert "missing input `nope` (for plunger_cmd)" in err and not (tmp_path / "fid3").exists()


CONTROLLER = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.pressure_demand = self.actuator_pressure = self.plunger_cmd = 0.0
        self.register_variable(Real("pressure_demand", causality=Fmi2Causality.input))
        self.register_variable(Real("actuator_pressure", causality=Fmi2Causality.input))
        self.register_variable(Real("plunger_cmd", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.plunger_cmd = 0.02 * (self.pressure_demand - self.actuator_pressure)
        return True
'''


def test_a_controller_fmu_as_the_surrogate_names_the_option(tmp_path, capsys):
    """Wrong roles: the message named `FMU x.fmu`, not the option it came from."""
    ctrl = build_fmu(CONTROLLER, tmp_path, cls="RoleCtrl")
    out = tmp_path / "fid"
    assert main(_fidelity(ctrl, out, "--scenario", "step_small")) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"ebs-surrogate fidelity: error: --plant {ctrl}: `plunger_cmd` is a Real "
                   "output, expected a Real input; `actuator_pressure` is a Real input, expected "
                   "a Real output; missing output `actuator_volume`")
    assert not out.exists()


INTEGER_COMMAND = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Integer, Real


class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.pressure_demand = 0.0
        self.actuator_pressure = 0.0
        self.plunger_cmd = 0
        self.register_variable(Real("pressure_demand", causality=Fmi2Causality.input))
        self.register_variable(Real("actuator_pressure", causality=Fmi2Causality.input))
        self.register_variable(Integer("plunger_cmd", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        return True
'''


def test_a_controller_with_an_integer_command_is_named_in_plain_words(physics_fmu, tmp_path,
                                                                     capsys):
    ctrl = build_fmu(INTEGER_COMMAND, tmp_path, cls="IntCtrl")
    out = tmp_path / "fid"
    argv = _fidelity(physics_fmu, out, "--scenario", "step_small", "--controller", str(ctrl))
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"ebs-surrogate fidelity: error: --controller {ctrl}: `plunger_cmd` (for "
                   "command) is an "
                   "Integer output, expected a Real output")  # it said "a Integer"
    assert not out.exists()


def test_physics_as_the_surrogate_says_where_physics_goes(tmp_path, capsys):
    out = tmp_path / "fid"
    assert main(_fidelity(Path("physics"), out)) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("ebs-surrogate fidelity: error: --plant physics: FMU not found; the physics "
                   "plant is the reference (the default), this takes the surrogate's FMU")
    assert not out.exists()
