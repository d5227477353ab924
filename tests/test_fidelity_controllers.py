"""``fidelity --controller`` takes every form ``closed-loop`` and ``test`` take.

It ran ``nominal`` and ``detuned`` only, so an engineer could not ask whether the surrogate
gives *their* controller the plant's verdict: a Python factory, a controller file and a
controller FMU now run in both loops, at the controller's own sample time when it has one.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ebs_surrogate.cli import main

from .slaves import build_fmu, role_fmu
from .test_closed_loop_robustness import _cli

pytestmark = pytest.mark.slow

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

FACTORY = """
from ebs_surrogate.closedloop.controllers import make_controller

def same():
    return make_controller("nominal", sample_time=0.001)

def slower():
    return make_controller("nominal", sample_time=0.002)
"""


def _fidelity(plant: Path, out: Path, controller: str, *args: str) -> list[str]:
    return ["fidelity", "--plant", str(plant), "--out", str(out), "--grid", "none",
            "--controller", controller, *args]


def _doc(out: Path) -> dict:
    return json.loads((out / "fidelity.json").read_text(encoding="utf-8"))


@pytest.fixture
def factory(tmp_path, monkeypatch, request):
    """A factory module of a name of its own (one process imports each name once)."""
    name = "my_ctrl_" + "".join(c if c.isalnum() else "_" for c in request.node.name)
    (tmp_path / f"{name}.py").write_text(FACTORY, encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    return name


def test_a_factory_of_the_nominal_controller_gives_its_results(physics_fmu, tmp_path, factory,
                                                               capsys):
    runs = {}
    for spec in ("nominal", f"{factory}:same"):
        out = tmp_path / spec.replace(":", "_")
        assert main(_fidelity(physics_fmu, out, spec, "--scenario", "step_small")) == 0
        runs[spec] = _doc(out)
    a, b = runs["nominal"], runs[f"{factory}:same"]
    assert b["controller"] == f"{factory}:same"
    assert a["scenarios"] == b["scenarios"] and a["held"] == b["held"]
    assert a["sample_time"] == b["sample_time"] == 0.001 and "scenario_sample_time" not in b
    assert "sample time" not in capsys.readouterr().out


def test_a_controller_with_its_own_sample_time_runs_every_case_at_it(physics_fmu, tmp_path,
                                                                    factory, capsys):
    out = tmp_path / "f"
    main(_fidelity(physics_fmu, out, f"{factory}:slower", "--scenario", "step_small",
                   "--grid", "coarse"))
    doc = _doc(out)
    assert doc["sample_time"] == 0.002 and doc["scenario_sample_time"] == 0.001
    assert doc["summary"]["incomplete_runs"] == []
    assert doc["scenarios"]["step_small"]["reference"]["metrics"]["t90"] is not None
    line = "every run at the controller's sample time 0.002 s, not the scenarios' 0.001 s"
    assert line in capsys.readouterr().out
    assert line in (out / "fidelity.md").read_text(encoding="utf-8")


def test_a_controller_file_runs(physics_fmu, tmp_path):
    out = tmp_path / "f"
    toml = EXAMPLES / "pi_controller.toml"
    main(_fidelity(physics_fmu, out, str(toml), "--scenario", "step_small"))
    doc = _doc(out)
    assert doc["controller"] == str(toml)
    assert doc["scenarios"]["step_small"]["reference_completed"]
    assert doc["scenarios"]["step_small"]["surrogate_completed"]


def test_a_controller_fmu_gives_the_in_process_controllers_results(physics_fmu, tmp_path):
    """The example FMU of the nominal controller (a PI with state) against the nominal
    controller: one FMU instance serves all four runs, so the results agree only if each
    run starts it afresh (a run that began with the last one's integrator would differ)."""
    fmu = build_fmu(EXAMPLES / "nominal_controller_fmu.py", tmp_path)
    docs = []
    for spec, out in ((str(fmu), tmp_path / "fmu"), ("nominal", tmp_path / "nominal")):
        proc = _cli(tmp_path, *_fidelity(physics_fmu, out, spec, "--scenario", "step_small",
                                         "--scenario", "hold_50bar"))
        assert proc.returncode == 0, proc.stdout + proc.stderr
        docs.append(_doc(out))
    assert docs[0]["controller"] == str(fmu)
    assert docs[0]["scenarios"] == docs[1]["scenarios"]


def test_a_controller_fmu_that_fails_fatally_stops_the_later_runs(physics_fmu, tmp_path):
    fmu = role_fmu("controller", tmp_path, step_when="type(self).inits >= 2 and "
                   "current_time >= 0.05", step_event="raise RuntimeError('boom')")
    out = tmp_path / "f"
    # in a process of its own: pythonfmu imports each slave module name once per process
    proc = _cli(tmp_path, *_fidelity(physics_fmu, out, str(fmu), "--scenario", "step_small",
                                     "--scenario", "hold_50bar"))
    doc = _doc(out)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert doc["scenarios"]["step_small"]["reference_completed"]
    assert not doc["scenarios"]["step_small"]["surrogate_completed"]
    assert doc["summary"]["incomplete_runs"] == ["step_small", "hold_50bar"]
    assert doc["summary"]["stopped"] == ("not run: the controller FMU returned fmi2Fatal in "
                                         "`step_small`")


@pytest.mark.parametrize("spec, words", [
    ("pid", "unknown controller"),
    ("missing.fmu", "missing.fmu"),
    ("no_such_module:make", "cannot import module `no_such_module`"),
])
def test_a_bad_controller_is_bad_input_and_keeps_the_earlier_run(physics_fmu, tmp_path, spec,
                                                                 words, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "f"
    assert main(_fidelity(physics_fmu, out, "nominal", "--scenario", "step_small")) == 0
    before = (out / "fidelity.json").read_bytes()
    capsys.readouterr()
    assert main(_fidelity(physics_fmu, out, spec, "--scenario", "step_small")) == 2
    err = capsys.readouterr().err
    assert err.startswith("ebs-surrogate fidelity: error: --controller ") and words in err, err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert (out / "fidelity.json").read_bytes() == before


def test_a_hung_controller_is_named(physics_fmu, tmp_path):
    fmu = role_fmu("controller", tmp_path, step_when="type(self).inits >= 2 and "
                   "current_time >= 0.05", step_event="while True: pass")
    out = tmp_path / "f"
    proc = _cli(tmp_path, "fidelity", "--plant", str(physics_fmu), "--controller", str(fmu),
                "--scenario", "step_small", "--scenario", "hold_50bar", "--grid", "none",
                "--out", str(out), "--timeout", "2")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    doc = _doc(out)
    assert doc["summary"]["incomplete_runs"] == ["step_small", "hold_50bar"]
    assert doc["summary"]["stopped"] == (
        f"timed out in `step_small`: controller {fmu} did not return from fmi2DoStep at "
        "t = 0.050 s of 0.8 s within 2 s (--timeout 2); the later runs were not run")
    later = doc["scenarios"]["hold_50bar"]["surrogate"]
    assert "Traceback" not in proc.stderr and later is not None
