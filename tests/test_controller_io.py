"""Controllers from names, controller files, Python factories and FMUs (controller_io)."""

from __future__ import annotations

import json
import math
import sys
import textwrap
from pathlib import Path

import control
import numpy as np
import pytest

from ebs_surrogate.cli.common import error_message
from ebs_surrogate.closedloop.control_design import NominalHydraulics
from ebs_surrogate.closedloop.controller_file import PIDDesign, TableFeedforward
from ebs_surrogate.closedloop.controller_io import FmuController, open_controller
from ebs_surrogate.closedloop.controllers import detuned_controller, nominal_controller
from ebs_surrogate.closedloop.harness import PhysicsPlant, run_closed_loop
from ebs_surrogate.closedloop.job import run_scenario
from ebs_surrogate.closedloop.plant_io import open_plant
from ebs_surrogate.closedloop.scenarios import load_scenario
from ebs_surrogate.errors import FmuError, ScenarioError

from .slaves import EXAMPLES, build_fmu

DETUNED_TOML = """
name = "detuned_copy"
[pid]
kp = {kp!r}
ki = {ki!r}
[prefilter]
tau = 0.010
[rate_limit]
reference = 3000.0
[saturation]
min = 0.0
max = 40.0
"""


def _drive(ctrl, n: int = 400, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    ref = np.repeat(rng.uniform(0, 150, n // 50), 50)
    meas = ref + rng.normal(0, 20, ref.size)
    ctrl.reset()
    return np.array([ctrl.update(r, m) for r, m in zip(ref, meas, strict=True)])


def test_controller_file_reproduces_the_detuned_controller(tmp_path):
    ref = detuned_controller()
    path = tmp_path / "detuned.toml"
    path.write_text(DETUNED_TOML.format(kp=ref.design.kp, ki=ref.design.ki))
    src = open_controller(str(path))
    ctrl = src.controller(1e-3)
    assert ctrl.name == "detuned_copy" and src.kind == "file"
    np.testing.assert_array_equal(_drive(ctrl), _drive(ref))


def test_example_controller_file_is_close_to_nominal():
    """The example file samples the nominal P-V curve; interpolation costs < 0.035 mm."""
    ctrl = open_controller(str(EXAMPLES / "pi_controller.toml")).controller(1e-3)
    hyd = NominalHydraulics()
    grid = np.linspace(0.0, 250.0, 2501)
    err = [ctrl.hydraulics.plunger_position(p) - hyd.plunger_position(p) for p in grid]
    assert np.max(np.abs(err)) < 0.035
    sc = load_scenario("step_100bar")
    a = run_closed_loop(ctrl, PhysicsPlant(), sc)
    b = run_closed_loop(nominal_controller(), PhysicsPlant(), sc)
    assert np.max(np.abs(a.pressure - b.pressure)) < 1.0


def test_pid_design_adds_a_filtered_derivative():
    d = PIDDesign(0.02, 2.0, kd=1e-4, tau_d=2e-3)
    w = 60.0
    expect = 0.02 + 2.0 / (1j * w) + 1e-4 * 1j * w / (2e-3 * 1j * w + 1)
    assert complex(d.transfer_function()(1j * w)) == pytest.approx(expect, rel=1e-12)
    sysd = control.c2d(control.ss(d.transfer_function()), 1e-3, method="tustin")
    assert np.all(np.abs(np.linalg.eigvals(np.asarray(sysd.A))) <= 1 + 1e-12)


def test_table_feedforward_holds_end_values():
    ff = TableFeedforward((0.0, 100.0), (0.0, 5.0), 2.5)
    assert ff.plunger_position(50.0) == pytest.approx(10.0)
    assert ff.plunger_position(400.0) == pytest.approx(20.0)
    assert ff.plunger_position(-5.0) == 0.0


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[pid]\nkp = 0.02\n", "missing key `pid.ki`"),
        ("[pid]\nkp = 0.02\nki = 1.0\nkd = 0.001\n", "`kd` needs `derivative_filter`"),
        ("[pid]\nkp = 0.02\nki = 'x'\n", "`ki` must be a number"),
        ("[pid]\nkp = 0.02\nki = 1.0\nki_extra = 2\n", "unknown key `pid.ki_extra`"),
        ("gains = 1\n", "unknown key `gains`"),
        ("sample_time = 0.001\n", "missing table `[pid]`"),
        ("[pid]\nkp = 0.02\nki = 1.0\n[saturation]\nmin = 5.0\nmax = 1.0\n",
         "`max` must exceed `min`"),
        ("[pid]\nkp = 0.02\nki = 1.0\n[feedforward]\npressure = [0, 10]\nvolume = [0, 1]\n",
         "missing key `feedforward.piston_area`"),
        ("[pid]\nkp = 0.02\nki = 1.0\n[feedforward]\npressure = [0, 0]\nvolume = [0, 1]\n"
         "piston_area = 3.8\n", "strictly increasing"),
        ("[pid\nkp = 1", "malformed TOML"),
    ],
)
def test_controller_file_errors_name_the_key(tmp_path, text, needle):
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=None) as info:
        open_controller(str(path))
    assert needle in str(info.value) and str(path) in str(info.value)


def test_factory_controller(tmp_path, monkeypatch):
    monkeypatch.chdir(EXAMPLES)
    src = open_controller("my_controller:make")
    ctrl = src.controller(1e-3)
    assert src.kind == "factory" and ctrl.sample_time == 1e-3
    res = run_closed_loop(ctrl, PhysicsPlant(), load_scenario("step_small"))
    assert res.ok and abs(res.pressure[-1] - 30.0) < 1.0
    sys.modules.pop("my_controller", None)


def test_factory_errors(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ScenarioError, match="cannot import module `no_such_mod`"):
        open_controller("no_such_mod:make")
    (tmp_path / "ctrl_bad.py").write_text(textwrap.dedent("""
        class NoUpdate:
            sample_time = 0.001
            def reset(self): pass
        class NoTs:
            def reset(self): pass
            def update(self, r, m): return 0.0
        class Raises:
            sample_time = 0.001
            def reset(self): pass
            def update(self, r, m):
                raise ValueError("boom")
        class ResetRaises(Raises):
            def reset(self):
                raise OSError("no reset")
        def reset_raises(): return ResetRaises()
        def no_update(): return NoUpdate()
        def no_ts(): return NoTs()
        def raises(): return Raises()
        def fails(): raise RuntimeError("cannot build")
    """))
    with pytest.raises(ScenarioError, match="has no function `missing`"):
        open_controller("ctrl_bad:missing")
    with pytest.raises(ScenarioError, match=r"has no `update\(\)`"):
        open_controller("ctrl_bad:no_update")
    with pytest.raises(ScenarioError, match="no numeric `sample_time`"):
        open_controller("ctrl_bad:no_ts")
    with pytest.raises(ScenarioError, match="the factory raised RuntimeError"):
        open_controller("ctrl_bad:fails")
    ctrl = open_controller("ctrl_bad:raises").controller(1e-3)
    res = run_closed_loop(ctrl, PhysicsPlant(), load_scenario("step_small"))
    assert not res.ok and res.n_samples == 1
    assert "controller step at t = 0.000 s failed" in res.message and "boom" in res.message
    ctrl = open_controller("ctrl_bad:reset_raises").controller(1e-3)
    res = run_closed_loop(ctrl, PhysicsPlant(), load_scenario("step_small"))
    assert not res.ok and res.n_samples == 0
    assert res.message.startswith("controller reset failed:") and "raised OSError" in res.message
    sys.modules.pop("ctrl_bad", None)


def test_unknown_controller_and_misplaced_map():
    with pytest.raises(ScenarioError, match="^controller pid9: unknown controller; give one of "
                       "nominal, detuned") as info:
        open_controller("pid9")
    assert error_message(info.value).startswith("--controller pid9: unknown controller")
    with pytest.raises(ScenarioError,
                       match="^controller_map: only applies to a controller FMU") as info:
        open_controller("nominal", controller_map="ref=x")
    assert error_message(info.value) == "--controller-map: only applies to a controller FMU"


@pytest.fixture(scope="module")
def controller_fmu(tmp_path_factory) -> Path:
    """The README's example: the nominal controller as a pythonfmu FMU."""
    return build_fmu(EXAMPLES / "nominal_controller_fmu.py", tmp_path_factory.mktemp("cfmu"))


def test_fmu_controller_steps_like_the_nominal_one(controller_fmu):
    fmu = FmuController(controller_fmu)
    try:
        assert fmu.sample_time == pytest.approx(1e-3)
        for _ in range(2):  # reset between runs restarts the controller
            np.testing.assert_array_equal(_drive(fmu, 300), _drive(nominal_controller(), 300))
    finally:
        fmu.close()


def test_fmu_controller_map_and_missing_variables(controller_fmu, tmp_path):
    with pytest.raises(FmuError) as info:
        open_controller(str(controller_fmu), controller_map="ref=p_ref,measured=p_meas")
    msg = str(info.value)
    assert "missing input `p_ref` (for ref)" in msg and "missing input `p_meas`" in msg
    assert "\n" not in msg
    with pytest.raises(FmuError, match="unknown role `reference`"):
        open_controller(str(controller_fmu), controller_map="reference=x")
    # the same FMU through a controller file with a [map] naming its own variables
    cfg = tmp_path / "ctrl.toml"
    cfg.write_text(f'fmu = "{controller_fmu}"\n[map]\nref = "pressure_demand"\n'
                   'command = "plunger_cmd"\n')
    with open_controller(str(cfg)) as src:
        assert src.kind == "fmu"
        np.testing.assert_array_equal(_drive(src.controller(1e-3), 100),
                                      _drive(nominal_controller(), 100))


def test_plant_step_must_fit_the_controller_sample_time(controller_fmu, tmp_path):
    from .test_harness import build_test_fmu

    coarse = build_test_fmu(tmp_path, "Coarse2ms", step=0.002)
    with open_controller(str(controller_fmu)) as ctrl, pytest.raises(
        FmuError, match="stepSize 0.002 s, which does not divide the controller sample time 0.001"
    ):
        open_plant(str(coarse), check_sample_time=ctrl.controller(1e-3).sample_time)


def test_scenario_runs_at_the_controller_sample_time(tmp_path):
    path = tmp_path / "c2.toml"
    path.write_text("sample_time = 0.002\n[pid]\nkp = 0.0261\nki = 2.09\n")
    sc = load_scenario("step_small")
    with open_controller(str(path)) as ctrl, \
            open_plant("physics", check_sample_time=0.002) as plant:
        run = run_scenario(sc, ctrl, plant)
    assert run.document["sample_time"] == 0.002
    assert run.result.n_samples == round(sc.duration / 0.002)
    assert math.isclose(run.result.time[1], 0.002)


@pytest.mark.parametrize("spec, hint", [
    ("my_pid.py:make", "give the module without `.py`: my_pid:make"),
    ("ctrl/my_pid.py:make", "without `.py`, run from ctrl or with it on PYTHONPATH: my_pid:make"),
    ("/abs/ctrl/my_pid.py:make", "run from /abs/ctrl or with it on PYTHONPATH: my_pid:make"),
    ("./my_pid.py:make", "give the module without `.py`: my_pid:make"),
    ("my_pid.py", "name the factory function, without `.py`: my_pid:FUNCTION"),
])
def test_a_python_file_as_controller_is_told_how_to_name_the_factory(spec, hint):
    # an engineer's first try is the file; "unknown controller" alone did not say what to write
    with pytest.raises(ScenarioError) as info:
        open_controller(spec)
    msg = error_message(info.value)
    assert msg.startswith(f"--controller {spec}: ") and msg.endswith(hint), msg
    assert "\n" not in msg


CTRL_2MS = """
import control
import numpy as np


class TwoMs:
    sample_time = 0.002

    def __init__(self):
        self.pi = control.ss(control.c2d(control.tf([0.02, 1.0], [1, 0]), 0.002, "tustin"))
        self.reset()

    def reset(self):
        self.x = np.zeros((self.pi.nstates, 1))

    def update(self, reference, measured):
        e = reference - measured
        u = (self.pi.C @ self.x + self.pi.D * e).item()
        self.x = self.pi.A @ self.x + self.pi.B * e
        return 0.146 * reference + u


def make():
    return TwoMs()
"""


def test_a_run_at_the_controllers_own_sample_time_says_so(tmp_path, monkeypatch, capsys):
    # a 2 ms controller on a 1 ms scenario ran at 2 ms and said nothing: the rows, the metrics'
    # resolution and `delay_samples` are the controller's, not what the scenario file reads
    from ebs_surrogate.cli import main

    monkeypatch.chdir(tmp_path)
    (tmp_path / "ctrl_2ms.py").write_text(CTRL_2MS)
    try:
        code = main(["closed-loop", "--plant", "physics", "--controller", "ctrl_2ms:make",
                     "--scenario", "step_small", "--out", "a"])
        out = capsys.readouterr().out
        assert code in (0, 1), out
        note = ("  run at the controller's sample time 0.002 s, not the scenario's 0.001 s "
                "(rows of result.csv, metrics and delay_samples at 0.002 s)")
        assert note in out.splitlines(), out
        doc = json.loads((tmp_path / "a" / "metrics.json").read_text())
        assert doc["sample_time"] == 0.002 and doc["info"]["scenario_sample_time"] == 0.001
        code = main(["test", "--plant", "physics", "--controller", "ctrl_2ms:make",
                     "--scenario", "step_small", "--out", "b"])
        line = capsys.readouterr().out.splitlines()[0]
        assert "at the controller's 0.002 s (the scenario's: 0.001 s)" in line, line
        # at the scenario's own sample time nothing is added
        code = main(["closed-loop", "--plant", "physics", "--controller", "nominal",
                     "--scenario", "step_small", "--out", "c"])
        out = capsys.readouterr().out
        assert "sample time" not in out, out
        assert "info" not in json.loads((tmp_path / "c" / "metrics.json").read_text())
    finally:
        sys.modules.pop("ctrl_2ms", None)
