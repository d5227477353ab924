"""``--timeout`` of ``test``, ``closed-loop`` and ``fidelity``: FMUs and controllers that hang.

Each command runs in a fresh process (the watchdog ends it with ``os._exit``); a hung FMU
sleeps for an hour or loops forever in its ``do_step`` or initialisation, and ``--timeout 2``
ends it after two seconds.
"""

from __future__ import annotations

import json
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.closedloop.watchdog import DEFAULT_LIMIT, TimeLimit, parse_timeout

from .slaves import role_fmu
from .test_closed_loop_robustness import _cli

#: From the second initialisation on (the second scenario), the step at t = 0.05 s hangs.
SECOND_RUN = "type(self).inits >= 2 and current_time >= 0.05"
SLEEP = "time.sleep(3600)"
LOOP = "while True: pass"
THREE = ["--scenario", "step_small", "--scenario", "hold_50bar", "--scenario", "step_100bar"]


def test_timeout_values():
    """The default is 60 s + 10 s per simulated second; a number is a fixed limit; 0 none."""
    assert DEFAULT_LIMIT.seconds(10.0) == 160.0
    assert DEFAULT_LIMIT.seconds(0.6) == pytest.approx(66.0)
    assert parse_timeout("5") == TimeLimit(5.0, 0.0)
    assert parse_timeout("0") is None


@pytest.mark.parametrize("value", ["-1", "nan", "inf", "soon", ""])
def test_bad_timeout_is_refused_in_one_line(value, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["closed-loop", "--plant", "physics", "--scenario", "step_small", "--out",
              str(tmp_path / "o"), "--timeout", value])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--timeout" in err and "0: no limit" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
@pytest.mark.parametrize(("role", "event"), [("plant", SLEEP), ("controller", LOOP)])
def test_a_hang_in_a_suite_fails_that_scenario_and_writes_every_report(physics_fmu, tmp_path,
                                                                      role, event, monkeypatch):
    """The second scenario hangs in fmi2DoStep: it fails after --timeout, naming the FMU, its
    file and the call; the third is not run; every report is written and parses; exit 1; the
    unpacked FMUs are removed."""
    fmu = role_fmu(role, tmp_path, step_when=SECOND_RUN, step_event=event)
    (tmp_path / "tmp").mkdir()
    monkeypatch.setenv("TMPDIR", str(tmp_path / "tmp"))
    args = (["--plant", str(physics_fmu), "--controller", str(fmu)] if role == "controller"
            else ["--plant", str(fmu)])
    out, report = tmp_path / "t", tmp_path / "t.xml"
    t0 = time.monotonic()
    proc = _cli(tmp_path, "test", *args, *THREE, "--out", str(out), "--junit", str(report),
                "--timeout", "2")
    assert time.monotonic() - t0 < 30
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert [r["completed"] for r in summary["scenarios"]] == [True, False, False]
    assert summary["n_failed"] >= 2
    hung = json.loads((out / "hold_50bar" / "metrics.json").read_text())["message"]
    assert hung == (f"timed out: {role} {fmu} did not return from fmi2DoStep at t = 0.050 s "
                    "of 10 s within 2 s (--timeout 2)")
    later = json.loads((out / "step_100bar" / "metrics.json").read_text())["message"]
    assert later.startswith(f"not run: {role} {fmu} stopped answering in scenario `hold_50bar`")
    # what the hung run recorded is kept: every sample up to the one at t = 0.050 s
    rows = (out / "hold_50bar" / "result.csv").read_text().splitlines()
    assert len(rows) == 1 + 51 and rows[-1].startswith("0.05")
    assert (out / "step_small" / "result.csv").read_text().count("\n") > 100
    cases = list(ET.parse(report).getroot().iter("testcase"))
    assert [c.get("name") for c in cases] == ["step_small", "hold_50bar", "step_100bar"]
    assert [c.find("error") is not None for c in cases] == [False, True, True]
    assert "FAIL  hold_50bar" in proc.stdout and "3 scenario(s)" in proc.stdout
    assert not [p.name for p in (tmp_path / "tmp").iterdir() if p.name.startswith("ebs-")]


@pytest.mark.slow
def test_a_controller_that_does_not_open_in_time_is_bad_input(tmp_path):
    (tmp_path / "never.py").write_text("def make():\n    while True:\n        pass\n",
                                       encoding="utf-8")
    proc = _cli(tmp_path, "test", "--plant", "physics", "--controller", "never:make",
                "--scenario", "step_small", "--out", str(tmp_path / "t"), "--timeout", "2")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stderr == ("ebs-surrogate test: error: --controller never:make did not return "
                           "from make() while it was opened within 2 s (--timeout 2)\n")
    assert not (tmp_path / "t").exists()


@pytest.mark.slow
def test_a_python_controller_in_an_endless_loop_fails_the_run(physics_fmu, tmp_path):
    (tmp_path / "stuck_ctrl.py").write_text(
        "class Stuck:\n"
        "    sample_time = 0.001\n"
        "    k = 0\n"
        "    def reset(self):\n"
        "        self.k = 0\n"
        "    def update(self, reference, measured):\n"
        "        self.k += 1\n"
        "        while self.k > 20:\n"
        "            pass\n"
        "        return 0.0\n"
        "def make():\n"
        "    return Stuck()\n", encoding="utf-8")
    out = tmp_path / "c"
    proc = _cli(tmp_path, "closed-loop", "--plant", str(physics_fmu), "--controller",
                "stuck_ctrl:make", "--scenario", "step_small", "--out", str(out),
                "--timeout", "2")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["completed"] is False
    assert doc["message"] == ("timed out: controller stuck_ctrl:make did not return from "
                              "update() at t = 0.020 s of 0.8 s within 2 s (--timeout 2)")
    rows = (out / "result.csv").read_text().splitlines()  # up to the sample at t = 0.020 s
    assert len(rows) == 1 + 21 and rows[-1].startswith("0.02")
    assert "nan" in rows[-1].split(",")[2] and "nan" not in rows[-2]  # no command returned
    assert "FAIL (timed out: controller stuck_ctrl:make" in proc.stdout


@pytest.mark.slow
def test_a_slow_fmu_times_out_with_how_far_it_came(tmp_path):
    """An FMU that answers, slowly (0.2 s a step), is not told from a hung one but by the
    simulated time it reached."""
    fmu = role_fmu("plant", tmp_path, step_when="True", step_event="time.sleep(0.2)")
    proc = _cli(tmp_path, "closed-loop", "--plant", str(fmu), "--scenario", "step_small",
                "--out", str(tmp_path / "c"), "--timeout", "1.5")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    doc = json.loads((tmp_path / "c" / "metrics.json").read_text())
    assert "did not return from fmi2DoStep at t = 0.00" in doc["message"]
    assert "within 1.5 s (--timeout 1.5)" in doc["message"]


@pytest.mark.slow
def test_a_hang_in_the_first_initialisation_is_bad_input(tmp_path):
    """An FMU that never finishes its first initialisation cannot run at all: exit 2, one
    line naming it and the call, no summary (as when it refuses to initialise)."""
    fmu = role_fmu("plant", tmp_path, init_when="True", init_event=SLEEP)
    out = tmp_path / "t"
    proc = _cli(tmp_path, "test", "--plant", str(fmu), *THREE, "--out", str(out),
                "--timeout", "2")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stderr == (f"ebs-surrogate test: error: --plant {fmu} did not return from "
                           "fmi2ExitInitializationMode (its first initialisation) within 2 s "
                           "(--timeout 2)\n")
    assert not (out / "summary.json").exists()


@pytest.mark.slow
def test_a_hang_in_a_re_initialisation_fails_that_scenario(physics_fmu, tmp_path):
    fmu = role_fmu("controller", tmp_path, init_when="type(self).inits >= 2",
                   init_event=SLEEP)
    out = tmp_path / "t"
    proc = _cli(tmp_path, "test", "--plant", str(physics_fmu), "--controller", str(fmu),
                *THREE[:4], "--out", str(out), "--timeout", "2")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    doc = json.loads((out / "hold_50bar" / "metrics.json").read_text())
    assert doc["message"] == (f"timed out: controller {fmu} did not return from "
                              "fmi2ExitInitializationMode within 2 s (--timeout 2)")
    summary = json.loads((out / "summary.json").read_text())
    assert [r["completed"] for r in summary["scenarios"]] == [True, False]


@pytest.mark.slow
@pytest.mark.parametrize("who", ["surrogate", "reference"])
def test_fidelity_reports_the_runs_a_hung_plant_did_not_complete(physics_fmu, tmp_path, who):
    fmu = role_fmu("plant", tmp_path, step_when=SECOND_RUN, step_event=LOOP)
    plants = (["--plant", str(fmu)] if who == "surrogate"
              else ["--plant", str(physics_fmu), "--reference", str(fmu)])
    out = tmp_path / "f"
    proc = _cli(tmp_path, "fidelity", *plants, *THREE, "--grid", "none", "--out", str(out),
                "--timeout", "2")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    doc = json.loads((out / "fidelity.json").read_text())
    assert doc["summary"]["incomplete_runs"] == ["hold_50bar", "step_100bar"]
    assert doc["scenarios"]["hold_50bar"]["reference_completed"] is (who == "surrogate")
    assert doc["summary"]["stopped"] == (
        f"timed out in `hold_50bar`: the {who} plant FMU {Path(fmu).name} did not return "
        "from fmi2DoStep at t = 0.050 s of 10 s within 2 s (--timeout 2); the later runs "
        "were not run")
    assert doc["summary"]["stopped"] in proc.stdout
    assert "runs completed: NOT all" in (out / "fidelity.md").read_text()
