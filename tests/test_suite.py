"""``ebs-surrogate test``: suites, summary.json, the JUnit report, controller FMUs end to end."""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.closedloop.scenarios import known_scenarios, scenario_dir
from ebs_surrogate.closedloop.suite import collect_scenarios, run_suite

from .slaves import EXAMPLES, SI_PLANT, build_fmu, set_units

SCHEMA = Path(__file__).parent / "data" / "junit-10.xsd"


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    cap = capsys.readouterr()
    return code, cap.out, cap.err


@pytest.fixture(scope="module")
def suite_fmus(tmp_path_factory, physics_fmu) -> dict[str, Path]:
    """The example controller FMU (the README's) and the session's physics plant FMU."""
    root = tmp_path_factory.mktemp("suite")
    return {
        "controller": build_fmu(EXAMPLES / "nominal_controller_fmu.py", root),
        "physics": physics_fmu,
    }


@pytest.fixture(scope="module")
def surrogate_fmu(tmp_path_factory, short_dir) -> Path:
    """A briefly trained actuator surrogate as an FMU."""
    root = tmp_path_factory.mktemp("surrogate")
    model = root / "actuator.json"
    assert main(["train", "--data", str(short_dir / "train.csv"), "--preset", "actuator",
                 "--max-iter", "3", "--out", str(model)]) == 0
    assert main(["export", str(model), "--out", str(root / "surrogate.fmu")]) == 0
    return root / "surrogate.fmu"


def _max_rel_diff(a, b) -> float:
    worst = 0.0
    for x, y in ((a.pressure, b.pressure), (a.command, b.command),
                 (a.outputs["actuator_volume"], b.outputs["actuator_volume"])):
        assert x.shape == y.shape
        span = float(x.max() - x.min()) or 1.0
        worst = max(worst, float(np.max(np.abs(x - y))) / span)
    return worst


@pytest.mark.slow
@pytest.mark.parametrize("plant", ["physics", "surrogate"])
def test_controller_fmu_equals_in_process_nominal_on_every_scenario(suite_fmus, request, tmp_path,
                                                                    plant):
    """Target: the pythonfmu nominal controller gives the in-process result to <= 1e-12."""
    path = suite_fmus["physics"] if plant == "physics" else request.getfixturevalue("surrogate_fmu")
    fmu_runs = run_suite(str(path), str(suite_fmus["controller"]), tmp_path / "f", plot=False).runs
    ref_runs = run_suite(str(path), "nominal", tmp_path / "n", plot=False).runs
    assert [r.scenario for r in fmu_runs] == known_scenarios()
    for a, b in zip(fmu_runs, ref_runs, strict=True):
        assert a.result.ok == b.result.ok
        assert _max_rel_diff(a.result, b.result) <= 1e-12, a.scenario
        assert a.document["limits"] == b.document["limits"]


def _validate(path: Path) -> None:
    import xmlschema

    xmlschema.XMLSchema(str(SCHEMA)).validate(str(path))


def test_junit_report_names_the_detuned_failures(suite_fmus, tmp_path):
    report = tmp_path / "junit.xml"
    res = run_suite(str(suite_fmus["physics"]), "detuned", tmp_path / "out",
                    scenarios=["step_100bar", "step_small"], baseline=True, junit=report,
                    plot=False)
    assert res.exit_code == 1 and res.n_failed == 2
    _validate(report)
    root = ET.parse(report).getroot()
    suite = root.find("testsuite")
    assert suite is not None and suite.get("tests") == "4" and suite.get("failures") == "4"
    cases = {c.get("name"): c for c in suite.iter("testcase")}
    assert set(cases) == {"step_100bar", "step_100bar [baseline]", "step_small",
                          "step_small [baseline]"}
    fail = cases["step_100bar"].find("failure")
    assert fail is not None and fail.get("type") == "limits"
    msg = fail.get("message", "")
    t90 = res.runs[0].document["limits"]["t90"]["value"]
    assert f"t90 = {t90:.6g} (limit <= 0.15)" in msg and "rise_time = " in msg
    bfail = cases["step_100bar [baseline]"].find("failure")
    assert bfail is not None and "t90 = " in bfail.get("message", "")
    assert "step_100bar.json" in bfail.get("message", "")
    props = {p.get("name"): p.get("value") for p in suite.iter("property")}
    assert props["controller"] == "detuned" and props["baseline"] == "shipped"
    # summary.json and one folder per scenario
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["n_failed"] == 2 and not summary["passed"]
    row = summary["scenarios"][0]
    assert row["scenario"] == "step_100bar" and not row["limits_passed"]
    assert any(line.startswith("t90 = ") for line in row["failed_limits"])
    assert sorted(p.name for p in (tmp_path / "out" / "step_100bar").iterdir()) == [
        "metrics.json", "result.csv"]
    # identical settings give an identical summary
    run_suite(str(suite_fmus["physics"]), "detuned", tmp_path / "again",
              scenarios=["step_100bar", "step_small"], baseline=True, plot=False)
    assert (tmp_path / "again" / "summary.json").read_bytes() == \
        (tmp_path / "out" / "summary.json").read_bytes()


def test_schema_check_can_fail(tmp_path):
    import xmlschema

    bad = tmp_path / "bad.xml"
    bad.write_text('<testsuites><testsuite tests="1" failures="0" errors="0">'
                   '<testcase name="a"/></testsuite></testsuites>')  # no suite name
    with pytest.raises(xmlschema.XMLSchemaValidationError):
        _validate(bad)


def test_plant_is_reset_between_scenarios(suite_fmus, tmp_path):
    suite = tmp_path / "suite"
    suite.mkdir()
    text = (scenario_dir() / "step_small.toml").read_text()
    for name in ("a_first", "b_again"):
        (suite / f"{name}.toml").write_text(text)
    res = run_suite(str(suite_fmus["physics"]), str(suite_fmus["controller"]), tmp_path / "out",
                    suite_dir=suite, plot=False)
    a, b = (tmp_path / "out" / n / "result.csv" for n in ("a_first", "b_again"))
    assert a.read_bytes() == b.read_bytes()
    assert res.runs[0].result.ok


def test_cli_suite_with_scenarios_and_suite_dir(suite_fmus, tmp_path, capsys):
    suite = tmp_path / "suite"
    suite.mkdir()
    (suite / "my_step.toml").write_text((scenario_dir() / "step_small.toml").read_text())
    code, out, err = run(capsys, "test", "--plant", str(suite_fmus["physics"]),
                         "--controller", str(EXAMPLES / "pi_controller.toml"),
                         "--scenario", "step_100bar", "--suite", str(suite),
                         "--out", str(tmp_path / "out"), "--junit", str(tmp_path / "r.xml"))
    assert code == 0, out + err
    lines = out.strip().splitlines()
    assert len(lines) == 3
    assert lines[0].startswith("PASS  step_100bar") and lines[1].startswith("PASS  my_step")
    assert "2 scenario(s)" in lines[2] and "2 passed, 0 failed" in lines[2]
    _validate(tmp_path / "r.xml")


def test_junit_never_replaces_an_input_or_the_summary(suite_fmus, tmp_path, capsys):
    """--junit naming the plant FMU, the scenario file or the run's summary.json is refused
    before anything runs, and the file is kept (it was replaced with XML, exit 0)."""
    import shutil

    plant = tmp_path / "plant.fmu"
    shutil.copy(suite_fmus["physics"], plant)
    scenario = tmp_path / "sc.toml"
    scenario.write_text((scenario_dir() / "step_small.toml").read_text())
    out = tmp_path / "out"
    code, _, _ = run(capsys, "test", "--plant", str(plant), "--scenario", str(scenario),
                     "--out", str(out), "--junit", str(tmp_path / "r.xml"))
    assert code == 0
    summary = out / "summary.json"
    for victim in (plant, scenario, summary):
        before = victim.read_bytes()
        code, _, err = run(capsys, "test", "--plant", str(plant), "--scenario", str(scenario),
                           "--out", str(out), "--junit", str(victim))
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert code == 2 and len(lines) == 1, err
        assert "is not a JUnit report" in lines[0]
        assert victim.read_bytes() == before
    # an earlier JUnit report is an output: it may be replaced
    code, _, _ = run(capsys, "test", "--plant", str(plant), "--scenario", str(scenario),
                     "--out", str(out), "--junit", str(tmp_path / "r.xml"))
    assert code == 0


def test_collect_scenarios_defaults_and_duplicates(tmp_path):
    assert [s.name for s in collect_scenarios()] == known_scenarios()
    with pytest.raises(Exception, match="two scenarios are named `step_small`"):
        collect_scenarios(["step_small", str(scenario_dir() / "step_small.toml")])
    with pytest.raises(Exception, match="no \\*.toml scenario files"):
        collect_scenarios(suite_dir=tmp_path)


def _assert_bad(code: int, err: str, out_dir: Path, *needles: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in lines[0], lines[0]
    assert not out_dir.exists()


def test_cli_bad_inputs_one_line_nothing_written(suite_fmus, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    junit = ["--junit", str(tmp_path / "r.xml")]
    base = ["test", "--plant", str(suite_fmus["physics"]), "--scenario", "step_small", "--out",
            str(out), *junit]
    # a controller FMU without the mapped variables
    code, _, err = run(capsys, *base, "--controller", str(suite_fmus["controller"]),
                       "--controller-map", "ref=p_ref")
    _assert_bad(code, err, out, "missing input `p_ref` (for ref)")
    # a plant unit that cannot be converted
    si = build_fmu(SI_PLANT, tmp_path, cls="PsiPlant")
    set_units(si, {"x_cmd": "m", "p_sys": "psi", "v_disp": "m3"})
    code, _, err = run(capsys, "test", "--plant", str(si), "--plant-map",
                       "plunger_cmd=x_cmd,actuator_pressure=p_sys,actuator_volume=v_disp",
                       "--scenario", "step_small", "--out", str(out), *junit)
    _assert_bad(code, err, out, "`p_sys`", "`psi`", "`bar`")
    # a controller file with a missing gain
    cfg = tmp_path / "c.toml"
    cfg.write_text("[pid]\nkp = 0.02\n")
    code, _, err = run(capsys, *base, "--controller", str(cfg))
    _assert_bad(code, err, out, "c.toml", "missing key `pid.ki`")
    # a factory that cannot be imported
    code, _, err = run(capsys, *base, "--controller", "nowhere.ctrl:make")
    _assert_bad(code, err, out, "cannot import module `nowhere.ctrl`")
    # the same checks through closed-loop
    code, _, err = run(capsys, "closed-loop", "--plant", str(suite_fmus["physics"]), "--scenario",
                       "step_small", "--out", str(out), "--controller", str(cfg))
    _assert_bad(code, err, out, "missing key `pid.ki`")
    # a missing baseline, and a JUnit path in a missing directory
    code, _, err = run(capsys, *base[:-2], "--baseline", str(tmp_path / "nobase"))
    _assert_bad(code, err, out, "nobase")
    code, _, err = run(capsys, *base[:-2], "--junit", str(tmp_path / "no" / "r.xml"))
    _assert_bad(code, err, out, "--junit")
    # the output folder as the report: it ran the suite and then named a temporary file
    code, _, err = run(capsys, *base[:-2], "--junit", str(out))
    _assert_bad(code, err, out, "--junit", "is the output directory")
    assert not (tmp_path / "r.xml").exists()


def test_readme_example_physics_with_controller_fmu_in_a_fresh_process(suite_fmus, tmp_path):
    """``test --plant physics --controller CTRL.fmu``: the physics FMU is built before the
    controller FMU is loaded (a loaded pythonfmu FMU would shadow pythonfmu's build files)."""
    proc = subprocess.run(
        [sys.executable, "-m", "ebs_surrogate.cli", "test", "--plant", "physics",
         "--controller", str(suite_fmus["controller"]), "--scenario", "step_small", "--baseline",
         "--out", str(tmp_path / "out"), "--junit", str(tmp_path / "r.xml")],
        capture_output=True, text=True, check=False, cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.startswith("PASS  step_small") and "baseline matches" in proc.stdout
    _validate(tmp_path / "r.xml")


def test_closed_loop_and_test_say_when_the_plant_fmu_extrapolated(surrogate_fmu, suite_fmus,
                                                                   tmp_path, capsys):
    # The surrogate is trained on 8 s of data; a demand of 190 bar takes it beyond them.
    scenario = tmp_path / "deep.toml"
    scenario.write_text('description = "0 -> 190 bar"\nduration = 0.4\nsample_time = 0.001\n'
                        '[reference]\nkind = "step"\ninitial = 0.0\nfinal = 190.0\n'
                        't_step = 0.05\n')
    code, out, _ = run(capsys, "closed-loop", "--plant", str(surrogate_fmu), "--scenario",
                       str(scenario), "--out", str(tmp_path / "cl"))
    assert code in (0, 1)
    doc = json.loads((tmp_path / "cl" / "metrics.json").read_text())
    assert doc["info"]["extrapolated"] is True
    assert "WARNING: the plant FMU extrapolated in this run" in out
    code, out, _ = run(capsys, "test", "--plant", str(surrogate_fmu), "--scenario",
                       str(scenario), "--out", str(tmp_path / "suite"))
    assert "the plant extrapolated" in out
    # The physics plant FMU has no training range: never flagged.
    code, out, _ = run(capsys, "closed-loop", "--plant", str(suite_fmus["physics"]),
                       "--scenario", str(scenario), "--out", str(tmp_path / "phys"))
    assert "extrapolated" not in out


def test_closed_loop_and_test_say_when_the_demand_goes_above_the_models_data(
        surrogate_fmu, suite_fmus, tmp_path, capsys):
    """A surrogate can stall below a demand above its data with every regressor inside its
    range, so that its `extrapolating` output never acts; the model file in the FMU says how
    high its data went."""
    from ebs_surrogate.closedloop.surrogate_file import surrogate_data_top

    top = surrogate_data_top(surrogate_fmu)
    assert top is not None and 10.0 < top < 400.0
    scenarios = {}
    for name, level in (("above", top + 5.0), ("below", top - 5.0)):
        scenarios[name] = tmp_path / f"{name}.toml"
        scenarios[name].write_text(
            f'duration = 0.3\nsample_time = 0.001\n[reference]\nkind = "step"\n'
            f'initial = 0.0\nfinal = {level}\nt_step = 0.05\n')
    code, out, _ = run(capsys, "closed-loop", "--plant", str(surrogate_fmu), "--scenario",
                       str(scenarios["above"]), "--out", str(tmp_path / "cl"))
    doc = json.loads((tmp_path / "cl" / "metrics.json").read_text())
    assert doc["info"]["demand_beyond_data"] == pytest.approx(top)
    assert (f"WARNING: the demand went above the highest pressure of the plant model's training "
            f"data ({top:.1f} bar)") in out
    code, out, _ = run(capsys, "closed-loop", "--plant", str(surrogate_fmu), "--scenario",
                       str(scenarios["below"]), "--out", str(tmp_path / "cl2"))
    doc = json.loads((tmp_path / "cl2" / "metrics.json").read_text())
    assert "demand_beyond_data" not in doc["info"] and "training data (" not in out
    code, out, _ = run(capsys, "test", "--plant", str(surrogate_fmu), "--scenario",
                       str(scenarios["above"]), "--scenario", str(scenarios["below"]),
                       "--out", str(tmp_path / "suite"))
    above, below = (line for line in out.splitlines() if line.startswith(("PASS", "FAIL")))
    assert f"the demand went above the plant's training data ({top:.1f} bar)" in above
    assert "training data" not in below
    # The physics plant has no training data to go above.
    code, out, _ = run(capsys, "closed-loop", "--plant", str(suite_fmus["physics"]),
                       "--scenario", str(scenarios["above"]), "--out", str(tmp_path / "phys"))
    assert "training data" not in out


def test_a_summary_json_the_tool_did_not_write_is_refused_and_kept(suite_fmus, tmp_path,
                                                                   capsys):
    """OUT/summary.json of someone else (the demo's, a file of the user's, a folder) is
    refused before anything runs or is removed; it was deleted on bad input, replaced on
    success."""
    plant = str(suite_fmus["physics"])
    malformed = tmp_path / "malformed.toml"
    malformed.write_text("duration = [\n")
    for i, content in enumerate(('{"my": "data"}', json.dumps({"actuator": {}, "seed": 0}),
                                 "not json", "")):
        out = tmp_path / f"out{i}"
        out.mkdir()
        (out / "summary.json").write_text(content)
        for scenario in ("step_small", str(malformed)):
            code, _, err = run(capsys, "test", "--plant", plant, "--scenario", scenario,
                               "--out", str(out))
            lines = [ln for ln in err.splitlines() if ln.strip()]
            assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
            if scenario == "step_small":
                assert lines[0].startswith(f"ebs-surrogate test: error: --out {out}: ")
                assert "summary.json exists and is not the summary of an earlier `test` run" \
                    in lines[0]
            assert (out / "summary.json").read_text() == content
            assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    folder = tmp_path / "outdir"
    (folder / "summary.json").mkdir(parents=True)
    code, _, err = run(capsys, "test", "--plant", plant, "--scenario", "step_small", "--out",
                       str(folder))
    assert code == 2 and "summary.json is a directory and is not the summary" in err
    assert sorted(p.name for p in folder.iterdir()) == ["summary.json"]
    # this command's own summary is replaced
    out = tmp_path / "own"
    for _ in range(2):
        code, _, err = run(capsys, "test", "--plant", plant, "--scenario", "step_small",
                           "--out", str(out))
        assert code == 0, err


def test_outputs_that_would_be_one_another_are_refused_before_the_run(suite_fmus, tmp_path,
                                                                      capsys):
    """--junit naming the summary, a scenario's folder or a file in it, and a scenario named
    summary.json or like the report: exit 2 before the first scenario runs (the JUnit XML
    replaced the summary with exit 0; a scenario `summary.json` ran, then failed)."""
    plant = str(suite_fmus["physics"])
    out = tmp_path / "out"
    text = (scenario_dir() / "step_small.toml").read_text()
    for name in ("summary.json", "j.xml", "."):
        (tmp_path / f"{name}.toml").write_text(text)

    def bad(*argv: str, needle: str) -> None:
        code, stdout, err = run(capsys, "test", "--plant", plant, "--out", str(out), *argv)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
        assert needle in lines[0], lines[0]
        assert not stdout and not out.exists()

    sc = ["--scenario", "step_small"]
    bad(*sc, "--junit", str(out / "summary.json"),
        needle=f"--junit {out / 'summary.json'}: is {out / 'summary.json'}, the run's summary")
    bad(*sc, "--junit", str(out / ".." / "out" / "summary.json"), needle="the run's summary")
    bad(*sc, "--junit", str(out / "summary.json" / "r.xml"), needle="lies inside")
    bad(*sc, "--junit", str(out / "step_small"),
        needle="is the results folder of scenario `step_small`")
    bad(*sc, "--junit", str(out / "step_small" / "metrics.json"),
        needle="written by scenario `step_small`")
    bad("--scenario", str(tmp_path / "summary.json.toml"),
        needle="scenario `summary.json` (")
    bad("--scenario", str(tmp_path / "j.xml.toml"), "--junit", str(out / "j.xml"),
        needle="is the results folder of scenario `j.xml`")
    bad("--scenario", str(tmp_path / "..toml"), needle="scenario `.`")
    # a report inside a scenario's folder, of another name, is fine
    code, _, err = run(capsys, "test", "--plant", plant, "--out", str(out), *sc, "--junit",
                       str(out / "step_small" / "r.xml"))
    assert code == 0, err
    _validate(out / "step_small" / "r.xml")
    json.loads((out / "summary.json").read_text())


def test_suite_file_and_a_scenario_given_twice_are_named_plainly(tmp_path):
    # `--suite mine.toml` said "directory not found" of a file that exists
    mine = tmp_path / "mine.toml"
    mine.write_text((scenario_dir() / "step_small.toml").read_text())
    with pytest.raises(Exception, match=r"^suite_dir .*mine.toml: is a file, not a directory; "
                       r"give a scenario file with --scenario"):
        collect_scenarios(suite_dir=mine)
    with pytest.raises(Exception, match=r"^suite_dir .*nothere: directory not found$"):
        collect_scenarios(suite_dir=tmp_path / "nothere")
    # one file given twice (--scenario and in --suite) named the same path as "two scenarios"
    with pytest.raises(Exception, match=r"^two scenarios are named `mine`: .*mine.toml is "
                       r"given twice; give each scenario once$"):
        collect_scenarios([str(mine)], suite_dir=tmp_path)
    with pytest.raises(Exception, match=r"^two scenarios are named `step_small`: .*step_small"
                       r".toml is given twice; give each scenario once$"):
        collect_scenarios(["step_small", "step_small"])
    # two different files of one name keep naming both
    other = tmp_path / "b"
    other.mkdir()
    (other / "mine.toml").write_text(mine.read_text())
    with pytest.raises(Exception, match=r"^two scenarios are named `mine` \(.*mine.toml and "
                       r".*b/mine.toml\)$"):
        collect_scenarios([str(mine)], suite_dir=other)
