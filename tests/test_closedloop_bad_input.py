"""Closed-loop commands on input from an outside audit: a user's controller that calls
``sys.exit()`` or whose ``reset()`` fails, names and values that broke the reports, numbers
that do not fit a float, sample times and windows the run cannot honour.

Bad input is one line naming the file, key or option (exit 2, nothing written); a failing
user controller is a FAIL of its scenario (exit 1, every report written).
"""

from __future__ import annotations

import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.closedloop.controller_io import open_controller
from ebs_surrogate.errors import ScenarioError

HEADER = "class C:\n    sample_time = 0.001\n    n = 0\n    def update(self, r, m): return 0.0\n"


def _module(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str, src: str) -> str:
    (tmp_path / f"{name}.py").write_text(src)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delitem(sys.modules, name, raising=False)
    return f"{name}:make"


def _one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("src, needle", [
    ("import sys\nsys.exit(0)\n" + HEADER + "    def reset(self): pass\ndef make(): return C()\n",
     "cannot import module `exit_ctrl`: SystemExit(0)"),
    (HEADER + "    def reset(self): pass\ndef make():\n    import sys\n    sys.exit(4)\n",
     "the factory raised SystemExit(4)"),
    ("import sys\nclass C:\n    @property\n    def sample_time(self): sys.exit(0)\n"
     "    def update(self, r, m): return 0.0\n    def reset(self): pass\n"
     "def make(): return C()\n", "its `sample_time` raised SystemExit(0)"),
    ("class C:\n    sample_time = '0.001'\n    def update(self, r, m): return 0.0\n"
     "    def reset(self): pass\ndef make(): return C()\n",
     "`sample_time` must be a number (s), got '0.001'"),
])
def test_a_factory_that_exits_while_it_is_opened_is_bad_input(tmp_path, monkeypatch, capsys,
                                                               src, needle):
    spec = _module(tmp_path, monkeypatch, "exit_ctrl", src)
    with pytest.raises(ScenarioError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        open_controller(spec)
    monkeypatch.delitem(sys.modules, "exit_ctrl", raising=False)
    code = main(["closed-loop", "--plant", "physics", "--controller", spec,
                 "--scenario", "step_small", "--out", str(tmp_path / "out")])
    assert code == 2
    assert needle in _one_line_error(capsys)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("fail", ["sys.exit(0)", "raise RuntimeError('reset broke')"])
def test_a_reset_that_fails_mid_suite_fails_its_scenario(physics_fmu, tmp_path, monkeypatch,
                                                         capsys, fail):
    # reset() is called once when the controller is opened, then before every scenario: the
    # third call is the second scenario's
    spec = _module(tmp_path, monkeypatch, "reset_ctrl", "import sys\n" + HEADER
                   + f"    def reset(self):\n        C.n += 1\n        if C.n >= 3: {fail}\n"
                   "def make(): return C()\n")
    out = tmp_path / "out"
    code = main(["test", "--plant", str(physics_fmu), "--controller", spec,
                 "--scenario", "step_small", "--scenario", "step_100bar", "--out", str(out),
                 "--junit", str(out / "junit.xml")])
    assert code == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_scenarios"] == 2 and summary["n_failed"] == 2
    doc = json.loads((out / "step_100bar" / "metrics.json").read_text())
    assert doc["completed"] is False and not doc["passed"]
    assert "reset() raised" in doc["message"]
    assert ("SystemExit(0)" if "exit" in fail else "reset broke") in doc["message"]
    assert (out / "step_100bar" / "result.csv").is_file()
    cases = ET.parse(out / "junit.xml").getroot().iter("testcase")
    assert [c.get("name") for c in cases] == ["step_small", "step_100bar"]
    assert "reset() raised" in capsys.readouterr().out


def test_a_reset_that_exits_fails_a_closed_loop_run(physics_fmu, tmp_path, monkeypatch, capsys):
    spec = _module(tmp_path, monkeypatch, "reset_ctrl", "import sys\n" + HEADER
                   + "    def reset(self):\n        C.n += 1\n        if C.n >= 2: sys.exit(0)\n"
                   "def make(): return C()\n")
    out = tmp_path / "out"
    code = main(["closed-loop", "--plant", str(physics_fmu), "--controller", spec,
                 "--scenario", "step_small", "--out", str(out)])
    assert code == 1
    assert "FAIL (controller reset failed" in capsys.readouterr().out
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["completed"] is False and "SystemExit(0)" in doc["message"]


def _result(message: str = "completed", command: float = 1.0) -> Any:
    from ebs_surrogate.closedloop.loop_result import ClosedLoopResult

    t = np.arange(5) * 1e-3
    return ClosedLoopResult(time=t, reference=np.full(5, 50.0), command=np.full(5, command),
                            outputs={"actuator_pressure": np.linspace(0.0, 1e308, 5),
                                     "actuator_volume": np.zeros(5)},
                            measured=np.zeros(5), statuses=np.zeros(5, dtype=np.int8),
                            ok=message == "completed", message=message, scenario="a$^$b",
                            plant="p$x", controller="c$")


def test_figures_draw_dollars_as_text_and_huge_values(tmp_path):
    from ebs_surrogate.reporting.plots import (
        new_figure,
        plot_closed_loop,
        plot_fidelity_overlay,
        save_figure,
    )

    fig, axes = new_figure(2)
    plot_closed_loop(_result("controller $x^$ failed", command=-1e308), axes)
    save_figure(fig, tmp_path / "loop.png")
    assert axes[0].get_title() == "a$^$b - c$ controller - p$x"
    fig, axes = new_figure(1)
    plot_fidelity_overlay({"ref $": _result(), "surr $^": _result()}, axes[0], title="s$^$")
    save_figure(fig, tmp_path / "overlay.png")
    assert (tmp_path / "loop.png").stat().st_size > 0
    assert (tmp_path / "overlay.png").stat().st_size > 0


def test_dollar_names_and_a_huge_command_still_give_every_file(tmp_path, monkeypatch, capsys):
    sc = tmp_path / "p$^$.toml"
    sc.write_text('duration = 0.2\nsample_time = 0.001\n[reference]\nkind = "step"\n'
                  "initial = 0.0\nfinal = 50.0\nt_step = 0.05\n[limits]\n"
                  "rms_error = { max = 5.0 }\n")
    spec = _module(tmp_path, monkeypatch, "huge_ctrl",
                   "class C:\n    sample_time = 0.001\n    name = 'x$^$'\n"
                   "    def update(self, r, m): return 1e308\n    def reset(self): pass\n"
                   "def make(): return C()\n")
    out = tmp_path / "out"
    code = main(["closed-loop", "--plant", "physics", "--controller", spec,
                 "--scenario", str(sc), "--out", str(out)])
    assert code == 1  # the limits fail; the run and its figure are there
    assert "WARNING" not in capsys.readouterr().out
    assert {p.name for p in out.iterdir()} == {"result.csv", "metrics.json", "response.png"}


def test_a_figure_that_cannot_be_drawn_keeps_the_results(tmp_path, monkeypatch, capsys):
    import ebs_surrogate.reporting.plots as plots

    def broken(*args: Any, **kwargs: Any) -> None:
        raise ValueError("cannot draw\nsecond line")

    monkeypatch.setattr(plots, "plot_closed_loop", broken)
    out = tmp_path / "out"
    out.mkdir()
    (out / "response.png").write_bytes(b"an earlier run's")
    code = main(["closed-loop", "--plant", "physics", "--scenario", "step_small",
                 "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    assert (f"WARNING: {out / 'response.png'} not written: the figure could not be drawn "
            "(ValueError: cannot draw)") in printed.splitlines()
    assert json.loads((out / "metrics.json").read_text())["passed"] is True
    assert (out / "result.csv").is_file() and not (out / "response.png").exists()


BIG = "1" + "0" * 400
STEP = '[reference]\nkind = "step"\ninitial = 0.0\nfinal = 100.0\nt_step = 0.05\n'


@pytest.mark.parametrize("text, needle", [
    (f"duration = {BIG}\nsample_time = 0.001\n{STEP}", "`duration` must be finite"),
    ('duration = 0.5\nsample_time = 0.001\n[reference]\nkind = "table"\n'
     f"time = [0.0, 0.05]\nvalue = [0.0, {BIG}]\n", "`reference.value` item 2"),
    (f"duration = 0.5\nsample_time = 0.001\n{STEP}[limits]\nrms_error = {{ max = {BIG} }}\n",
     "[limits.rms_error]: `max` must be finite"),
    (f"duration = 0.5\nsample_time = 0.001\n{STEP}[options]\neval_start = {BIG}\n",
     "`eval_start` must be finite"),
    (f"duration = 0.5\nsample_time = 0.001\n{STEP}[options]\ndelay_samples = {BIG}\n",
     "`options.delay_samples` (an integer of 401 digits) must be less than"),
])
def test_integers_beyond_the_floats_in_a_scenario_are_named(tmp_path, capsys, text, needle):
    sc = tmp_path / "big.toml"
    sc.write_text(text)
    code = main(["closed-loop", "--plant", "physics", "--scenario", str(sc),
                 "--out", str(tmp_path / "out")])
    assert code == 2
    err = _one_line_error(capsys)
    assert needle in err and str(sc) in err
    assert BIG not in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("text, needle", [
    (f"[pid]\nkp = {BIG}\nki = 2.029\n", "[pid]: `kp` must be a number in a float's range"),
    (f"sample_time = {BIG}\n[pid]\nkp = 0.02\nki = 2.029\n", "`sample_time` must be a number"),
    (f"[pid]\nkp = 0.02\nki = 2.029\n[saturation]\nmax = {BIG}\n", "[saturation]: `max`"),
])
def test_integers_beyond_the_floats_in_a_controller_file_are_named(tmp_path, capsys, text,
                                                                  needle):
    ctl = tmp_path / "big.toml"
    ctl.write_text(text)
    code = main(["closed-loop", "--plant", "physics", "--controller", str(ctl),
                 "--scenario", "step_small", "--out", str(tmp_path / "out")])
    assert code == 2
    err = _one_line_error(capsys)
    assert needle in err and "an integer of 401 digits" in err


def test_a_subnormal_sample_time_is_refused(tmp_path, capsys):
    sc = tmp_path / "subn.toml"
    sc.write_text('duration = 5e-321\nsample_time = 5e-324\n[reference]\nkind = "step"\n'
                  "initial = 0.0\nfinal = 100.0\nt_step = 0.0\n")
    code = main(["closed-loop", "--plant", "physics", "--scenario", str(sc),
                 "--out", str(tmp_path / "out")])
    assert code == 2
    err = _one_line_error(capsys)
    assert f"{sc}: `sample_time` (4.94066e-324 s) is below 1e-09 s" in err
    ctl = tmp_path / "fast.toml"
    ctl.write_text("sample_time = 1e-12\n[pid]\nkp = 0.02536\nki = 2.029\n")
    code = main(["test", "--plant", "physics", "--controller", str(ctl),
                 "--scenario", "step_small", "--out", str(tmp_path / "out")])
    assert code == 2
    assert "`sample_time` (1e-12 s) is below 1e-09 s" in _one_line_error(capsys)


@pytest.mark.parametrize("command", ["closed-loop", "test"])
def test_eval_start_is_checked_at_the_controllers_sample_time(tmp_path, capsys, command):
    sc = tmp_path / "late.toml"
    sc.write_text('duration = 0.5\nsample_time = 0.001\n[reference]\nkind = "table"\n'
                  "time = [0.0, 0.05]\nvalue = [0.0, 50.0]\n[options]\neval_start = 0.498\n"
                  "[limits]\nrms_error = { max = 5.0 }\n")
    ctl = tmp_path / "c2.toml"
    ctl.write_text("sample_time = 0.002\n[pid]\nkp = 0.02536\nki = 2.029\n")
    out = tmp_path / "out"
    code = main([command, "--plant", "physics", "--controller", str(ctl),
                 "--scenario", str(sc), "--out", str(out)])
    assert code == 2
    err = _one_line_error(capsys)
    assert (f"{sc}: `options.eval_start` (0.498 s) leaves 1 sample(s) to score at the "
            "controller's sample time (0.002 s)") in err
    assert not out.exists()


@pytest.mark.parametrize("option, name, text, needle", [
    ("--scenario", "pedal.toml", 'duration = 0.5\nsample_time = 0.001\n[reference]\n'
     'kind = "pedal"\ntravel = 1e300\nt_start = 0.1\nramp_time = 0.1\n',
     "the pressure demand is inf bar at 0.101 s; a demand above 10000 bar is not a brake "
     "pressure; check `reference.travel` (1e+300 mm)"),
    ("--controller", "kd.toml", "[pid]\nkp = 0.02536\nki = 2.029\nkd = 0.001\n"
     "derivative_filter = 1e-300\n",
     "[pid]: `derivative_filter` (1e-300 s) is below 1e-06 of the sample time (0.001 s)"),
    ("--controller", "tau.toml", "[pid]\nkp = 0.02536\nki = 2.029\n[prefilter]\ntau = 1e-300\n",
     "[prefilter]: `tau` (1e-300 s) is below 1e-06 of the sample time (0.001 s)"),
    ("--controller", "slow.toml", "[pid]\nkp = 0.02536\nki = 2.029\n[prefilter]\ntau = 1e150\n",
     "[prefilter]: `tau` (1e+150 s) is above 1e+06 s"),
])
def test_extreme_values_are_named_without_library_warnings(tmp_path, capsys, option, name,
                                                            text, needle):
    import warnings

    path = tmp_path / name
    path.write_text(text)
    args = ["closed-loop", "--plant", "physics", "--scenario", "step_small",
            "--out", str(tmp_path / "out"), option, str(path)]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code = main(args)
    assert code == 2
    assert needle in _one_line_error(capsys)
    assert [str(w.message) for w in caught] == []


def test_an_empty_scenario_name_and_a_controller_folder_are_named(tmp_path, capsys):
    out = str(tmp_path / "out")
    assert main(["closed-loop", "--plant", "physics", "--scenario", "", "--out", out]) == 2
    assert "empty name" in _one_line_error(capsys)
    folder = tmp_path / "ctl.toml"
    folder.mkdir()
    assert main(["closed-loop", "--plant", "physics", "--controller", str(folder),
                 "--scenario", "step_small", "--out", out]) == 2
    assert f"{folder} is a folder" in _one_line_error(capsys)
    sc = tmp_path / "null.toml"
    sc.write_text('duration = 0.5\nsample_time = 0.001\n[reference]\nkind = "csv"\n'
                  'file = "/dev/null"\n')
    assert main(["closed-loop", "--plant", "physics", "--scenario", str(sc), "--out", out]) == 2
    assert "/dev/null is not a regular file" in _one_line_error(capsys)
