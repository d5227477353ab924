"""Scenario references given as data: kinds ``table`` and ``csv`` (good files and bad input)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.closedloop.controllers import nominal_controller
from ebs_surrogate.closedloop.harness import PhysicsPlant, run_closed_loop
from ebs_surrogate.closedloop.scenarios import load_scenario
from ebs_surrogate.errors import ScenarioError

HEAD = """\
description = "replayed demand"
duration = 0.3
sample_time = 0.001

"""
TABLE = HEAD + """\
[reference]
kind = "table"
time = [0.0, 0.05, 0.10, 0.20]
value = [0.0, 0.0, 80.0, 40.0]

[limits]
rms_error = { max = 40.0 }
"""


def _write(tmp_path: Path, text: str, name: str = "case.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_table_linear_and_hold(tmp_path):
    sc = load_scenario(_write(tmp_path, TABLE))
    r = sc.reference_signal(np.array([0.0, 0.075, 0.10, 0.15, 0.25]))
    np.testing.assert_allclose(r, [0.0, 40.0, 80.0, 60.0, 40.0])
    hold = TABLE.replace("value =", 'interpolation = "hold"\nvalue =')
    held = load_scenario(_write(tmp_path, hold))
    r = held.reference_signal(np.array([0.0, 0.075, 0.10, 0.15, 0.25]))
    np.testing.assert_allclose(r, [0.0, 0.0, 80.0, 80.0, 40.0])
    assert sc.step is None and sc.kind == "table"


def test_csv_relative_to_toml_and_closed_loop(tmp_path):
    sub = tmp_path / "logs"
    sub.mkdir()
    t = np.arange(0, 0.31, 0.01)
    demand = np.where(t >= 0.05, 60.0, 0.0)
    rows = "\n".join(f"{a:.3f},{b:.1f},{7.0:.1f}" for a, b in zip(t, demand, strict=True))
    (sub / "rec.csv").write_text("time,pressure_demand,other\n" + rows + "\n", encoding="utf-8")
    body = '[reference]\nkind = "csv"\nfile = "logs/rec.csv"\n'
    sc = load_scenario(_write(tmp_path, HEAD + body))
    ref = sc.reference_signal()
    assert ref.shape == (300,) and ref[0] == 0.0 and ref[100] == pytest.approx(60.0)
    other = load_scenario(_write(tmp_path, HEAD + body + 'column = "other"\n'))
    assert np.all(other.reference_signal() == 7.0)
    res = run_closed_loop(nominal_controller(), PhysicsPlant(), sc)
    assert res.ok and res.pressure[-1] == pytest.approx(60.0, abs=3.0)


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ('kind = "table"\ntime = [0.0, 0.1]\n', "missing key `reference.value`"),
        ('kind = "table"\ntime = [0.0]\nvalue = [1.0]\n', "at least 2 numbers"),
        ('kind = "table"\ntime = [0.0, 0.1, 0.2]\nvalue = [1.0, 2.0]\n', "has 3 items"),
        ('kind = "table"\ntime = [0.0, 0.2, 0.1]\nvalue = [1.0, 2.0, 3.0]\n',
         "item 3 (0.1) is not after item 2"),
        ('kind = "table"\ntime = [0.0, "a"]\nvalue = [1.0, 2.0]\n', "item 2 must be a finite"),
        ('kind = "table"\ntime = [-0.1, 0.1]\nvalue = [1.0, 2.0]\n', "start at 0 or later"),
        ('kind = "table"\ntime = [0.0, 0.1]\nvalue = [1.0, nan]\n', "item 2 must be a finite"),
        ('kind = "table"\ntime = 0.0\nvalue = [1.0, 2.0]\n', "must be an array"),
        ('kind = "table"\ntime = [0.0, 0.1]\nvalue = [1.0, 2.0]\ninterpolation = "cubic"\n',
         "`reference.interpolation` must be one of linear, hold"),
        ('kind = "table"\ntime = [0.0, 0.1]\nvalue = [1.0, 2.0]\nfile = "x.csv"\n',
         "unknown key `reference.file`"),
        ('kind = "csv"\n', "missing key `reference.file`"),
        ('kind = "csv"\nfile = 3\n', "`file` must be str"),
        ('kind = "csv"\nfile = "nope.csv"\n', "nope.csv not found"),
        ('kind = "csv"\nfile = "."\n', "is a folder, expected a CSV file"),  # was "not found"
        ('kind = "csv"\nfile = ""\n', "`reference.file` is empty"),  # was "... is a folder"
        ('kind = "table"\ntime = [0.3, 0.4]\nvalue = [1.0, 2.0]\n',
         "the demand samples start at 0.3 s, after the end of the run"),
        ('kind = "table"\ntime = [0.0, 0.1]\nvalue = [0.0, -5.0]\n',
         "the pressure demand is -5 bar at 0.1 s"),
        # sampled at 1 kHz these alias (a 1 MHz triangle was a constant demand, and passed)
        ('kind = "triangle"\nlow = 10.0\nhigh = 50.0\nfrequency = 1e6\nt_start = 0.05\n',
         "`reference.frequency` 1e.06 Hz is not below half the sample rate (500 Hz"),
        ('kind = "sine_sweep"\nmean = 50.0\namplitude = 10.0\nf_start = 1.0\nf_end = 500.0\n'
         't_start = 0.0\n', "`reference.f_end` 500 Hz is not below half the sample rate"),
        # a measurement noise no sensor has (it was accepted, and the run passed)
        ('kind = "table"\ntime = [0.0, 0.1]\nvalue = [1.0, 2.0]\n[options]\nnoise_rms = 1e300\n',
         "`options.noise_rms` 1e.300 bar is above 10000 bar"),
    ],
)
def test_bad_table_and_csv_references(tmp_path, body, message):
    with pytest.raises(ScenarioError, match=message.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[")):
        load_scenario(_write(tmp_path, HEAD + "[reference]\n" + body))


@pytest.mark.parametrize(
    ("csv_text", "message"),
    [
        ("time,demand\n0,1\n0.1,2\n", "no column `pressure_demand`"),
        ("t,pressure_demand\n0,1\n0.1,2\n",
         r"missing `time` column \(s, the first column\); found: t"),
        ("time,pressure_demand\n0,1\n0.1,x\n", "row 3"),
        ("time,pressure_demand\n0,1\n0,2\n", "duplicate time stamp"),
        ("time,pressure_demand\n0,1\n", "at least 2 samples"),
        ("time,pressure_demand\n0,1\n0.1,2\n", "`reference.column` `time` is the time column"),
    ],
)
def test_bad_demand_csv(tmp_path, csv_text, message):
    (tmp_path / "d.csv").write_text(csv_text, encoding="utf-8")
    column = 'column = "time"\n' if "is the time column" in message else ""
    path = _write(tmp_path, HEAD + '[reference]\nkind = "csv"\nfile = "d.csv"\n' + column)
    with pytest.raises(ScenarioError, match=message) as info:
        load_scenario(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_cli_bad_csv_scenario_exits_2_one_line(tmp_path, capsys):
    (tmp_path / "d.csv").write_text("time,pressure_demand\n0,1\n0.1,oops\n", encoding="utf-8")
    path = _write(tmp_path, HEAD + '[reference]\nkind = "csv"\nfile = "d.csv"\n')
    out = tmp_path / "run"
    code = main(["closed-loop", "--plant", "physics", "--scenario", str(path), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "d.csv" in err and "row 3" in err
    assert "Traceback" not in err and not out.exists()


def test_a_recorded_demand_may_dip_below_zero(tmp_path):
    # a recording carries sensor noise around 0 bar: replayed as it is
    (tmp_path / "d.csv").write_text("time,pressure_demand\n0,-0.2\n0.1,50\n", encoding="utf-8")
    sc = load_scenario(_write(tmp_path, HEAD + '[reference]\nkind = "csv"\nfile = "d.csv"\n'))
    assert sc.reference_signal()[0] == pytest.approx(-0.2)


def test_a_logged_demand_beside_text_columns_replays(tmp_path):
    """A logger's CSV with a text status column and an empty one refused the scenario
    ("column `status` row 2: not a number"), though only `time` and the demand are replayed;
    `train` and `evaluate` already read such a file."""
    rows = "".join(f"{k / 100:.2f},{10.0 * k:g},{'OK' if k % 2 else 'HOLD'},\n" for k in range(11))
    (tmp_path / "d.csv").write_text("time,pressure_demand,status,note\n" + rows, encoding="utf-8")
    path = _write(tmp_path, HEAD + '[reference]\nkind = "csv"\nfile = "d.csv"\n')
    ref = load_scenario(path).reference_signal()
    assert ref[0] == 0.0 and ref[50] == 50.0
    other = _write(tmp_path, HEAD + '[reference]\nkind = "csv"\nfile = "d.csv"\n'
                   'column = "demand"\n', name="other.toml")
    with pytest.raises(ScenarioError, match="no column `demand` .*found: time, "
                                            "pressure_demand, status, note"):
        load_scenario(other)
