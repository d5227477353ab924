"""The closed-loop harness on broken controllers, plants, baselines and inputs.

FMUs that answer fmi2Fatal, non-finite commands and plant outputs, baselines that cannot be
compared, inputs refused before anything runs or is written.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.closedloop.baselines import baseline_dir, load_baseline, resolve_baseline
from ebs_surrogate.closedloop.controller_io import open_controller
from ebs_surrogate.closedloop.controllers import nominal_controller
from ebs_surrogate.closedloop.harness import PhysicsPlant, run_closed_loop
from ebs_surrogate.closedloop.job import run_closed_loop_job
from ebs_surrogate.closedloop.scenario_model import Limit
from ebs_surrogate.closedloop.scenarios import load_scenario, scenario_dir
from ebs_surrogate.closedloop.suite import run_suite
from ebs_surrogate.errors import DataError, FmuError, ScenarioError
from ebs_surrogate.fmu.host import parse_map

from .slaves import build_fmu, role_fmu

REPO = Path(__file__).resolve().parents[1]

RAISING_CONTROLLER = '''
from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Real


class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, step_size=0.001)
        self.pressure_demand = 0.0
        self.actuator_pressure = 0.0
        self.plunger_cmd = 0.0
        self.k = 0
        self.register_variable(Real("pressure_demand", causality=Fmi2Causality.input))
        self.register_variable(Real("actuator_pressure", causality=Fmi2Causality.input))
        self.register_variable(Real("plunger_cmd", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.k += 1
        self.plunger_cmd = 0.05 * (self.pressure_demand - self.actuator_pressure)
        if self.k > 100:
            raise RuntimeError("controller bug")
        return True
'''

RAISING_PLANT = '''
import os
import signal

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Real


class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, step_size=0.001)
        self.plunger_cmd = 0.0
        self.actuator_pressure = 0.0
        self.actuator_volume = 0.0
        self.register_variable(Real("plunger_cmd", causality=Fmi2Causality.input))
        self.register_variable(Real("actuator_pressure", causality=Fmi2Causality.output))
        self.register_variable(Real("actuator_volume", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        if {when}:
            {event}
        self.actuator_pressure += step_size / 0.01 * (8.0 * self.plunger_cmd
                                                      - self.actuator_pressure)
        self.actuator_volume = {volume}
        return True
'''
#: What RAISING_PLANT does from t = 0.1 s on: raise, as a plant with a bug.
BUG = {"when": "current_time >= 0.1", "event": "raise RuntimeError('plant bug')"}


def _cli(tmp_path: Path, *argv: str) -> subprocess.CompletedProcess[str]:
    """The command line in a fresh process (a crash there must not take pytest with it).

    Ctrl-C is restored to its default in the child: a shell that starts the tests in the
    background ignores SIGINT, the child would inherit that, and Python then installs no
    handler for it (nor does the command line, which respects an ignored SIGINT).
    """
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "ebs_surrogate.cli", *argv], capture_output=True,
                          text=True, check=False, cwd=tmp_path, env=env, timeout=300,
                          preexec_fn=_default_sigint)


def _default_sigint() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture(scope="module")
def broken_fmus(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("broken")
    return {
        "controller": build_fmu(RAISING_CONTROLLER, root, cls="CtrlRaise"),
        "plant": build_fmu(RAISING_PLANT, root, cls="LagRaise", volume="0.38 * self.plunger_cmd",
                           **BUG),
        "nan_volume": build_fmu(RAISING_PLANT, root, cls="LagInfVol", **BUG,
                                volume="float('inf') if current_time >= 0.05 else 0.0"),
    }


@pytest.mark.slow
def test_fmi2fatal_controller_and_plant_end_the_run_without_a_crash(broken_fmus, physics_fmu,
                                                                      tmp_path):
    """A pythonfmu FMU raising in do_step answers fmi2Fatal: the tool reports it (exit 1) and
    never calls the instance again (freeing it unloaded its library: a segfault later)."""
    for plant, controller, who in ((str(physics_fmu), str(broken_fmus["controller"]), "controller"),
                                   (str(broken_fmus["plant"]), "nominal", "plant")):
        out = tmp_path / f"cl_{who}"
        proc = _cli(tmp_path, "closed-loop", "--plant", plant, "--controller", controller,
                    "--scenario", "step_100bar", "--out", str(out))
        assert proc.returncode == 1, proc.stdout + proc.stderr
        assert "run did not complete" in proc.stdout and "returned fmi2Fatal" in proc.stdout
        doc = json.loads((out / "metrics.json").read_text())
        assert not doc["completed"] and "fmi2Fatal" in doc["message"]
        assert (out / "response.png").is_file()
    # a suite: the later scenario is not run (no fmi2Reset of the dead instance), but reported
    proc = _cli(tmp_path, "test", "--plant", str(physics_fmu), "--controller",
                str(broken_fmus["controller"]), "--scenario", "step_100bar", "--scenario",
                "step_small", "--plots", "--out", str(tmp_path / "t"), "--junit",
                str(tmp_path / "t.xml"))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "not run: the controller FMU returned fmi2Fatal in scenario `step_100bar`" in proc.stdout
    summary = json.loads((tmp_path / "t" / "summary.json").read_text())
    assert summary["n_failed"] == 2 and not summary["passed"]
    errors = ET.parse(tmp_path / "t.xml").getroot().iter("error")
    assert [e.get("message", "").split(":")[0] for e in errors] == ["run did not complete"] * 2


@pytest.mark.slow
@pytest.mark.parametrize("role", ["controller", "plant"])
def test_an_fmu_that_refuses_its_re_initialisation_fails_that_scenario(physics_fmu, tmp_path,
                                                                        role):
    """The second scenario's fmi2Reset + initialisation fails (fmi2Fatal here): that scenario
    fails, the third is reported as not run, every report is written, exit 1 (it was exit 2,
    "bad input", with no summary or JUnit report of the scenario that had run)."""
    fmu = role_fmu(role, tmp_path, init_when="type(self).inits >= 2",
                   init_event="raise RuntimeError('second initialisation refused')")
    args = (["--plant", str(physics_fmu), "--controller", str(fmu)] if role == "controller"
            else ["--plant", str(fmu)])
    out = tmp_path / "t"
    proc = _cli(tmp_path, "test", *args, "--scenario", "step_small", "--scenario",
                "hold_50bar", "--scenario", "step_100bar", "--out", str(out), "--junit",
                str(tmp_path / "t.xml"))
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert [r["completed"] for r in summary["scenarios"]] == [True, False, False]
    doc = json.loads((out / "hold_50bar" / "metrics.json").read_text())
    what = "controller reset" if role == "controller" else "plant re-initialisation"
    assert f"{what} failed" in doc["message"] and "failed to initialise" in doc["message"]
    assert f"not run: the {role} FMU returned fmi2Fatal in scenario `hold_50bar`" in proc.stdout
    cases = ET.parse(tmp_path / "t.xml").getroot().iter("testcase")
    assert [c.get("name") for c in cases] == ["step_small", "hold_50bar", "step_100bar"]


@pytest.mark.slow
@pytest.mark.parametrize(("name", "code", "word"), [("SIGTERM", 143, "terminated"),
                                                   ("SIGINT", 130, "interrupted")])
def test_a_signal_during_a_python_fmu_step_interrupts_the_run(tmp_path, name, code, word):
    """The FMU's C layer turns the signal's exception into fmi2Fatal; the run still ends as
    interrupted (not as a failed run with results written)."""
    plant = build_fmu(RAISING_PLANT, tmp_path, cls=f"Lag{name.title()}",
                      when="0.1 <= current_time < 0.1 + 0.5 * step_size",  # one step
                      event=f"os.kill(os.getpid(), signal.{name})",  # arrives inside the step
                      volume="0.38 * self.plunger_cmd")
    proc = _cli(tmp_path, "closed-loop", "--plant", str(plant), "--scenario", "step_100bar",
                "--out", str(tmp_path / "out"))
    assert proc.returncode == code, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == f"ebs-surrogate closed-loop: {word}"
    assert not (tmp_path / "out").exists()


def test_non_finite_plant_output_stops_the_run_and_blames_the_plant(broken_fmus, tmp_path):
    run = run_closed_loop_job(str(broken_fmus["nan_volume"]), "step_small", tmp_path / "o")
    assert run.exit_code == 1 and not run.document["completed"]
    assert "the plant LagInfVol.fmu gave a non-finite output (actuator_volume = inf)" in \
        run.document["message"]
    csv = (tmp_path / "o" / "result.csv").read_text()
    assert "inf" not in csv


class _Const:
    """An in-process controller returning ``value`` from sample ``at`` on."""

    sample_time = 0.001
    name = "const"

    def __init__(self, value: float, at: int = 0) -> None:
        self.value, self.at, self.k = value, at, 0

    def reset(self) -> None:
        self.k = 0

    def update(self, reference_bar: float, measured_bar: float) -> float:
        self.k += 1
        return self.value if self.k > self.at else 1.0


def test_non_finite_command_of_any_controller_stops_the_run():
    sc = load_scenario("step_small")
    res = run_closed_loop(_Const(math.nan, at=5), PhysicsPlant(sc.sample_time), sc)
    assert not res.ok and "returned a non-finite command nan" in res.message
    assert res.n_samples == 6 and math.isnan(res.command[-1])  # what it returned, not 0
    res = run_closed_loop(_Const(math.inf), PhysicsPlant(sc.sample_time), sc)
    assert not res.ok and res.command[-1] == math.inf


class _NanPlant(PhysicsPlant):
    k = 0

    def step(self, plunger_cmd_mm: float) -> tuple[float, float]:
        p, v = super().step(plunger_cmd_mm)
        self.k += 1
        return (math.nan if self.k > 50 else p), v


def test_non_finite_plant_output_is_caught_before_the_controller_sees_it():
    sc = load_scenario("step_small")
    res = run_closed_loop(nominal_controller(), _NanPlant(sc.sample_time), sc, plant_name="nan")
    assert not res.ok
    assert res.message.startswith("plant step at t = ") and "actuator_pressure = nan" in res.message
    assert all(math.isfinite(p) for p in res.pressure)


def test_limits_allow_float_noise_of_the_sample_grid():
    assert Limit("rise_time", max=0.12).check(0.12000000000000001)
    assert Limit("rise_time", min=0.12).check(0.11999999999999999)
    assert not Limit("rise_time", max=0.12).check(0.1201)
    assert not Limit("rise_time", max=0.12).check(math.nan)


def _bad_baseline(tmp_path: Path, metrics: object) -> Path:
    base = tmp_path / "bl"
    base.mkdir(exist_ok=True)
    doc = json.loads((baseline_dir() / "step_small.json").read_text())
    doc["metrics"] = metrics
    (base / "step_small.json").write_text(json.dumps(doc))
    return base


def test_baselines_that_would_pass_anything_or_cannot_compare_are_refused(tmp_path):
    base = _bad_baseline(tmp_path, {})
    with pytest.raises(DataError, match=r"step_small.json: `metrics` must be a non-empty"):
        load_baseline(base / "step_small.json")
    base = _bad_baseline(tmp_path, {"t90": "fast"})
    with pytest.raises(DataError, match=r"step_small.json: metric `t90` must be a number"):
        load_baseline(base / "step_small.json")
    # a misspelt metric compared with nothing and failed the run (exit 1) as a regression
    base = _bad_baseline(tmp_path, {"t90": 0.1, "t_90": 0.1})
    with pytest.raises(DataError, match=r"step_small.json: unknown metric `t_90` \(the metrics "
                       r"are dead_time, rise_time, t90"):
        load_baseline(base / "step_small.json")
    load_baseline(baseline_dir() / "step_small.json")


def test_bad_baseline_later_in_a_suite_runs_and_writes_nothing(physics_fmu, tmp_path, capsys):
    base = _bad_baseline(tmp_path, {"t90": "fast"})
    out = tmp_path / "out"
    code = main(["test", "--plant", str(physics_fmu), "--scenario", "step_100bar", "--scenario",
                 "step_small", "--baseline", str(base), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "step_small.json" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_shipped_baselines_cannot_be_overwritten_through_a_path(tmp_path):
    shipped = baseline_dir()
    for spec in (str(shipped), str(REPO / "sims" / "baselines"), str(shipped / "step_small.json"),
                 str(shipped / ".." / "builtin_baselines")):
        with pytest.raises(DataError, match="shipped baselines are read-only"):
            resolve_baseline(spec, "step_small", for_writing=True)
    with pytest.raises(DataError, match=r"baseline .*nodir: directory not found"):
        resolve_baseline(tmp_path / "nodir", "step_small", for_writing=True)
    own = resolve_baseline(tmp_path, "step_small", for_writing=True)
    assert own == tmp_path / "step_small.json"


@pytest.mark.slow
def test_update_baseline_refuses_a_run_that_did_not_complete(physics_fmu, tmp_path, monkeypatch):
    (tmp_path / "crashy_ctrl.py").write_text(
        "class C:\n    sample_time = 0.001\n    def __init__(self): self.k = 0\n"
        "    def reset(self): self.k = 0\n"
        "    def update(self, r, m):\n        self.k += 1\n"
        "        if self.k > 50: raise ZeroDivisionError('bug')\n        return 1.0\n"
        "def make(): return C()\n")
    monkeypatch.chdir(tmp_path)
    base = tmp_path / "bl"
    base.mkdir()
    run = run_closed_loop_job(str(physics_fmu), "step_small", tmp_path / "o",
                              controller="crashy_ctrl:make", baseline=base, update_baseline=True)
    assert run.exit_code == 1 and not run.document["completed"]
    assert run.document["baseline"]["updated"] is False
    assert not (base / "step_small.json").exists()
    # a missing baseline directory is refused before the run, naming --baseline; no --out made
    code = main(["closed-loop", "--plant", str(physics_fmu), "--scenario", "step_small",
                 "--baseline", str(tmp_path / "nobase"), "--update-baseline", "--out",
                 str(tmp_path / "o2")])
    assert code == 2 and not (tmp_path / "o2").exists()


@pytest.mark.parametrize("text, needle", [
    ("[pid]\nkp = inf\nki = 2.0\n", "`kp` must be finite"),
    ("sample_time = inf\n[pid]\nkp = 0.03\nki = 2.0\n", "`sample_time` must be finite"),
    ("[pid]\nkp = 0.03\nki = 2.0\n[prefilter]\ntau = inf\n", "`tau` must be finite"),
])
def test_controller_file_with_infinite_values_is_refused(tmp_path, text, needle):
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=needle):
        open_controller(str(path))


_STEP = ('sample_time = 0.001\n[reference]\nkind = "step"\ninitial = 0.0\nfinal = 10.0\n'
         't_step = 0.1\n')


@pytest.mark.parametrize("text, needle", [
    ("duration = 1e12\n" + _STEP, r"`duration` 1e\+12 s is 1e\+15 samples"),
    ("duration = 0.3\n" + _STEP + "[options]\ndelay_samples = 300\n",
     r"`options.delay_samples` \(300\) must be less than the 300 samples"),
    # it ran, printed numpy's overflow warnings and failed its limits
    ("duration = 0.3\n" + _STEP.replace("final = 10.0", "final = 1e300"),
     r"the pressure demand is 1e\+300 bar at 0.1 s; a demand above 10000 bar is not"),
])
def test_scenario_too_long_or_delayed_beyond_its_end_is_refused(tmp_path, text, needle):
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=needle):
        load_scenario(path)


@pytest.mark.parametrize("ts, needle", [
    # it blamed the scenario's delay_samples ("less than the 0 samples of the run")
    ("100.0", "the controller's sample time 100 s is longer than `duration` (0.3 s)"),
    # it ran 0.3 s as round(0.3 / 0.007) = 43 samples, 0.301 s, without a word
    ("0.007", "`duration` (0.3 s) is not a whole number of the controller's sample times "
              "(0.007 s): 42.8571 samples"),
])
def test_a_controller_sample_time_that_does_not_fit_the_scenario_is_refused(
        tmp_path, capsys, ts, needle):
    ctrl = tmp_path / "c.toml"
    ctrl.write_text(f"sample_time = {ts}\n[pid]\nkp = 0.03\nki = 2.0\n")
    scenario = tmp_path / "s.toml"
    scenario.write_text("duration = 0.3\n" + _STEP)
    for command in ("closed-loop", "test"):
        out = tmp_path / command
        code = main([command, "--plant", "physics", "--controller", str(ctrl), "--scenario",
                     str(scenario), "--out", str(out)])
        err = capsys.readouterr().err.strip()
        assert code == 2 and len(err.splitlines()) == 1 and needle in err, err
        assert f"{scenario}: " in err and not out.exists()


def test_bad_seed_is_refused_before_anything_is_written(tmp_path, capsys):
    for command in ("closed-loop", "test"):
        out = tmp_path / command
        code = main([command, "--plant", "physics", "--scenario", "step_small", "--seed", "-1",
                     "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 2 and "--seed: must be a whole number >= 0, got -1" in err
        assert not out.exists()


def test_one_variable_for_two_roles_is_refused():
    roles = {"plunger_cmd": "plunger_cmd", "actuator_pressure": "actuator_pressure",
             "actuator_volume": "actuator_volume"}
    with pytest.raises(FmuError, match="plant_map: `actuator_pressure` is mapped to"):
        parse_map("actuator_volume=actuator_pressure", roles, option="plant_map")


def test_factory_module_of_the_current_directory_comes_first(tmp_path, monkeypatch):
    other = tmp_path / "site"
    other.mkdir()
    src = ("class C:\n    sample_time = 0.001\n    origin = {!r}\n    def reset(self): pass\n"
           "    def update(self, r, m): return 0.0\ndef make(): return C()\n")
    (other / "ebs_probe_ctrl.py").write_text(src.format("installed"))
    here = tmp_path / "here"
    here.mkdir()
    (here / "ebs_probe_ctrl.py").write_text(src.format("mine"))
    monkeypatch.chdir(here)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(here))]
                        + [str(other)])
    monkeypatch.delitem(sys.modules, "ebs_probe_ctrl", raising=False)
    ctrl = open_controller("ebs_probe_ctrl:make").controller(0.001)
    assert ctrl.inner.origin == "mine"  # type: ignore[attr-defined]
    # a name the process has already imported (python-control) cannot be the user's
    (here / "control.py").write_text(src.format("mine"))
    with pytest.raises(ScenarioError, match="module `control` in .* has the name"):
        open_controller("control:make")


@pytest.mark.parametrize("body, needle", [
    ("    def update(self, r): return 0.0\n", r"update\(\) must take"),
    ("    def update(self, r, m): return 'abc'\n", r"update\(\) returned 'abc', not a number"),
])
def test_broken_controller_objects_are_refused_up_front(tmp_path, monkeypatch, body, needle):
    (tmp_path / "broken_ctrl.py").write_text(
        "class C:\n    sample_time = 0.001\n    def reset(self): pass\n" + body
        + "def make(): return C()\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delitem(sys.modules, "broken_ctrl", raising=False)
    with pytest.raises(ScenarioError, match=needle):
        open_controller("broken_ctrl:make")


def test_sys_exit_in_a_controller_ends_its_run_only(tmp_path, monkeypatch):
    (tmp_path / "exit_ctrl.py").write_text(
        "import sys\nclass C:\n    sample_time = 0.001\n    k = 0\n"
        "    def reset(self): self.k = 0\n"
        "    def update(self, r, m):\n        self.k += 1\n"
        "        if self.k > 3: sys.exit(3)\n        return 0.0\ndef make(): return C()\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delitem(sys.modules, "exit_ctrl", raising=False)
    ctrl = open_controller("exit_ctrl:make").controller(0.001)
    sc = load_scenario("step_small")
    res = run_closed_loop(ctrl, PhysicsPlant(sc.sample_time), sc)
    assert not res.ok and "update() raised SystemExit(3)" in res.message


def test_real_time_factor_has_two_significant_digits():
    from ebs_surrogate.cli.loop import _two_digits

    assert [_two_digits(x) for x in (0.4567, 7.04, 14.4, 1234.0)] == ["0.46", "7", "14", "1200"]


@pytest.mark.slow
def test_suite_checks_every_input_first_and_leaves_no_stale_report(physics_fmu, tmp_path,
                                                                    monkeypatch):
    out = tmp_path / "out"
    # the JUnit report may go into the output directory on a first run
    res = run_suite(str(physics_fmu), "nominal", out, scenarios=["step_small"],
                    junit=out / "junit.xml")
    assert res.exit_code == 0 and (out / "junit.xml").is_file()
    # a scenario the plant cannot run (step size 1 ms, sample time 1.5 ms) comes second:
    # refused before the first runs, nothing written, and the earlier reports are kept as
    # they were (bad input destroys no output; they were removed)
    bad = tmp_path / "b_slow.toml"
    bad.write_text((scenario_dir() / "step_small.toml").read_text().replace(
        "sample_time = 0.001", "sample_time = 0.0015").replace(
        "duration = 0.8", "duration = 0.9"))  # 600 samples of 1.5 ms
    result_csv = (out / "step_small" / "result.csv").stat().st_mtime_ns
    reports = {p: p.read_bytes() for p in (out / "summary.json", out / "junit.xml")}
    with pytest.raises(FmuError, match="does not divide"):
        run_suite(str(physics_fmu), "nominal", out, scenarios=["step_small", str(bad)],
                  junit=out / "junit.xml")
    assert {p: p.read_bytes() for p in reports} == reports
    assert (out / "step_small" / "result.csv").stat().st_mtime_ns == result_csv
    with pytest.raises(FmuError, match="does not divide"):
        run_suite(str(physics_fmu), "nominal", tmp_path / "out2",
                  scenarios=["step_small", str(bad)])
    assert not (tmp_path / "out2").exists()
    res = run_suite(str(physics_fmu), "nominal", out, scenarios=["step_small"],
                    junit=out / "junit.xml")
    assert (out / "summary.json").is_file()
    # a run that breaks half-way leaves no summary or JUnit report of the earlier run
    import ebs_surrogate.closedloop.suite as suite_mod

    calls = []

    def boom(*args, **kwargs):
        calls.append(1)
        raise RuntimeError("interrupted")

    monkeypatch.setattr(suite_mod, "run_scenario", boom)
    with pytest.raises(RuntimeError):
        run_suite(str(physics_fmu), "nominal", out, scenarios=["step_small"],
                  junit=out / "junit.xml")
    assert calls and not (out / "summary.json").exists() and not (out / "junit.xml").exists()


def test_a_run_whose_files_cannot_all_be_written_leaves_none(physics_fmu, tmp_path, monkeypatch):
    # A full disk after result.csv and metrics.json left those two without response.png.
    import ebs_surrogate.reporting.plots as plots

    def full(*args, **kwargs):
        raise DataError("cannot write response.png: No space left on device")

    monkeypatch.setattr(plots, "save_figure", full)
    for out in (tmp_path / "new", tmp_path / "old"):
        if out.name == "old":
            out.mkdir()
            (out / "notes.txt").write_text("mine")
        with pytest.raises(DataError, match="No space left"):
            run_closed_loop_job(str(physics_fmu), "step_small", out)
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["notes.txt", "old"]


def test_bad_input_to_test_keeps_the_earlier_reports_byte_identical(physics_fmu, tmp_path,
                                                                   capsys):
    """A mistyped --scenario, a bad baseline or --seed, an unusable --junit: exit 2, and the
    summary.json and JUnit report of the last good run are kept (they were removed)."""
    out = tmp_path / "out"
    junit = out / "j.xml"
    good = ["test", "--plant", str(physics_fmu), "--scenario", "step_small", "--out", str(out),
            "--junit", str(junit)]
    assert main(good) == 0
    capsys.readouterr()
    before = {p: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    malformed = tmp_path / "malformed.toml"
    malformed.write_text("duration = [\n")
    bad_base = _bad_baseline(tmp_path, {"t90": "fast"})
    for argv in (
        ["--scenario", str(malformed)],
        ["--scenario", "no_such_scenario"],
        ["--baseline", str(bad_base)],
        ["--baseline", str(tmp_path / "nobase")],
        ["--seed", "-1"],
        ["--controller", "nowhere.ctrl:make"],
    ):
        code = main([*good, *argv])
        err = capsys.readouterr().err
        assert code == 2 and len(err.strip().splitlines()) == 1, (argv, err)
        after = {p: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
        assert after == before, argv
    # --junit elsewhere, in a missing folder: the report in OUT is not this run's, kept too
    code = main([*good[:-1], str(tmp_path / "no" / "j.xml")])
    assert code == 2 and junit.read_bytes() == before[junit]


@pytest.mark.parametrize("change, needle", [
    (lambda d: d["tolerances"].update(t90={"relative": 0.2}),
     "unknown key `relative` in the tolerance of `t90` (the keys are rel, abs)"),
    (lambda d: d["tolerances"].update(t90={"rel": 0.0, "absolute": 0.01}),
     "unknown key `absolute` in the tolerance of `t90`"),
    (lambda d: d["tolerances"].update(t_90={"rel": 0.2, "abs": 0.0}),
     "unknown metric `t_90` in `tolerances`"),
    (lambda d: d.update(metric={"t90": 0.08}, extra_key=1), "unknown key `metric` (the keys are"),
    (lambda d: d.update(scenario="step_small"),
     "`scenario` is `step_small`, but the file is used for scenario `step_100bar`"),
    (lambda d: d["tolerances"].update(t90={"rel": "0.2"}),
     "tolerance `rel` of `t90` must be a number"),
])
def test_misspelt_or_unknown_baseline_keys_are_refused(physics_fmu, tmp_path, capsys, change,
                                                       needle):
    """A misspelt tolerance key became a tolerance of 0 (exit 1 with no hint), an unknown
    metric, top-level key or the baseline of another scenario was ignored (exit 0)."""
    doc = json.loads((baseline_dir() / "step_100bar.json").read_text())
    doc["metrics"]["t90"] = 0.080
    change(doc)
    path = tmp_path / "b.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(DataError, match="b.json: "):
        load_baseline(path, "step_100bar")
    out = tmp_path / "out"
    for cmd in ("test", "closed-loop"):
        code = main([cmd, "--plant", str(physics_fmu), "--scenario", "step_100bar",
                     "--baseline", str(path), "--out", str(out)])
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
        assert f"baseline {path}: " in lines[0] and needle in lines[0], lines[0]
        assert not out.exists()


def test_every_baseline_the_tool_ships_or_writes_is_accepted(physics_fmu, tmp_path, capsys):
    for path in sorted(baseline_dir().glob("*.json")):
        load_baseline(path, path.stem)
    base = tmp_path / "bl"
    base.mkdir()
    argv = ["closed-loop", "--plant", str(physics_fmu), "--scenario", "step_small", "--out",
            str(tmp_path / "o"), "--baseline", str(base)]
    assert main([*argv, "--update-baseline"]) == 0
    written = base / "step_small.json"
    load_baseline(written, "step_small")
    assert main([*argv, "--update-baseline"]) == 0  # keeping its tolerances
    assert main(argv) == 0
    assert main(["test", *argv[1:]]) == 0
    # an update keeps the old file's tolerances: misspelt ones are refused before the run,
    # and the file is kept
    doc = json.loads(written.read_text())
    doc["tolerances"]["t90"] = {"relative": 0.2}
    written.write_text(json.dumps(doc))
    before = written.read_bytes()
    capsys.readouterr()
    assert main([*argv, "--update-baseline"]) == 2
    assert "unknown key `relative` in the tolerance of `t90`" in capsys.readouterr().err
    assert written.read_bytes() == before
    # a file without metrics (tolerances only) may be updated
    written.write_text(json.dumps({"tolerances": {"default": {"rel": 0.1, "abs": 0.0}}}))
    assert main([*argv, "--update-baseline"]) == 0
    assert json.loads(written.read_text())["tolerances"] == {"default": {"rel": 0.1, "abs": 0.0}}
    load_baseline(written, "step_small")
