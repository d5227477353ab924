"""End-to-end tests of the ``ebs-surrogate`` command line: results and every bad-input path."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.data import Dataset, read_csv, write_csv
from ebs_surrogate.identification.modelfile import load_model
from ebs_surrogate.identification.regressors import free_run


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def assert_one_line_error(code: int, err: str, *needles: str) -> None:
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.fixture(scope="module")
def paper_model(short_dir: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("m") / "paper.json"
    code = main(["train", "--data", str(short_dir / "train.csv"), "--preset", "paper",
                 "--mfs", "2", "--max-iter", "5", "--out", str(out)])
    assert code == 0
    return out


def test_generate_writes_the_default_set(reference_dir: Path):
    names = sorted(p.name for p in reference_dir.iterdir())
    assert names == ["manifest.json", "steps.csv", "train.csv", "val1.csv", "val2.csv",
                     "val3.csv"]
    manifest = json.loads((reference_dir / "manifest.json").read_text())
    assert manifest["signals"]["actuator_pressure"]["unit"] == "bar"
    # the manifest lists the files by their names (it said "train", not "train.csv")
    assert sorted(manifest["files"]) == [n for n in names if n.endswith(".csv")]
    train = read_csv(reference_dir / "train.csv")
    assert train.duration >= 60.0 and abs(train.sample_time - 1e-3) < 1e-12


@pytest.mark.slow
def test_generate_is_deterministic(tmp_path, capsys, reference_dir):
    code, _, _ = run(capsys, "generate", "--out", str(tmp_path), "--seed", "0")
    assert code == 0
    for name in ("train.csv", "steps.csv", "val2.csv", "manifest.json"):
        assert (tmp_path / name).read_bytes() == (reference_dir / name).read_bytes()


def test_generate_unwritable_out(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, _, err = run(capsys, "generate", "--out", str(blocker / "sub"))
    assert_one_line_error(code, err, f"--out {blocker / 'sub'}: {blocker} is not a directory")


def test_train_predict_evaluate(paper_model: Path, short_dir: Path, tmp_path, capsys):
    model = load_model(paper_model)
    assert model.structure.inputs == ("pedal_travel", "mc_pressure")
    assert model.params.n_mfs == (2, 2)
    pred = tmp_path / "pred.csv"
    code, out, _ = run(capsys, "predict", str(paper_model), str(short_dir / "val1.csv"),
                       "--out", str(pred))
    assert code == 0 and "wrote" in out
    ds = read_csv(pred)
    assert ds.columns == ("actuator_volume", "actuator_pressure")
    # Every bit of the free run: the file reads back to the doubles the model computed.
    Y, _ = free_run(model, read_csv(short_dir / "val1.csv"))
    np.testing.assert_array_equal(np.column_stack([ds[c] for c in ds.columns]), Y)
    report = tmp_path / "m.json"
    code, out, _ = run(capsys, "evaluate", str(paper_model), str(short_dir / "val1.csv"),
                       "--json", str(report))
    assert code == 0
    metrics = json.loads(report.read_text())["outputs"]
    assert set(metrics) == {"actuator_volume", "actuator_pressure"}
    truth = read_csv(short_dir / "val1.csv")["actuator_pressure"]
    err = (truth - ds["actuator_pressure"])[1:]  # scored: the samples the model computes
    rmse = float(np.sqrt(np.mean(err**2)))
    assert metrics["actuator_pressure"]["rmse"] == pytest.approx(rmse, rel=1e-6)


def test_evaluate_names_the_terms_a_record_takes_beyond_the_training_data(
        paper_model: Path, short_dir: Path, tmp_path, capsys):
    ds = read_csv(short_dir / "val1.csv")
    deeper = Dataset(ds.time, {**{c: ds[c] for c in ds.columns},
                               "pedal_travel": 3.0 * ds["pedal_travel"]},
                     ds.units, name="deeper")
    write_csv(deeper, tmp_path / "deeper.csv")
    code, out, _ = run(capsys, "evaluate", str(paper_model), str(tmp_path / "deeper.csv"),
                       "--json", str(tmp_path / "r.json"))
    assert code == 0
    terms = [e["term"] for e in json.loads((tmp_path / "r.json").read_text())["excursions"]]
    assert "pedal_travel(k-1)" in terms
    line = next(x for x in out.splitlines() if x.strip().startswith("pedal_travel(k-1):"))
    assert "in deeper.csv, trained on" in line and "% above" in line
    # said to be the record's own regressors, apart from the free run's share outside the range
    assert "deeper.csv's own regressors (from its measured signals) go beyond the training " \
        "data:" in out
    code, out, _ = run(capsys, "train", "--data", str(short_dir / "train.csv"), "--preset",
                       "paper", "--mfs", "2", "--max-iter", "2", "--validation",
                       str(tmp_path / "deeper.csv"), "--out", str(tmp_path / "m.json"))
    assert code == 0
    assert "deeper.csv goes beyond the training data:" in out
    assert any(x.strip().startswith("pedal_travel(k-1):") for x in out.splitlines())


def test_train_same_settings_same_bytes(paper_model: Path, short_dir: Path, tmp_path):
    again = tmp_path / "again.json"
    assert main(["train", "--data", str(short_dir / "train.csv"), "--preset", "paper",
                 "--mfs", "2", "--max-iter", "5", "--out", str(again)]) == 0
    assert again.read_bytes() == paper_model.read_bytes()


def test_train_unknown_signal(short_dir, tmp_path, capsys):
    code, _, err = run(capsys, "train", "--data", str(short_dir / "train.csv"),
                       "--inputs", "pedal_travel,brake_light", "--outputs", "actuator_pressure",
                       "--out", str(tmp_path / "m.json"))
    assert_one_line_error(code, err, "--inputs: unknown signal `brake_light`; train.csv has")
    assert not (tmp_path / "m.json").exists()


def test_train_constant_signal_names_file_and_term(tmp_path, capsys):
    n = 200
    t = np.arange(n) * 0.01
    y = np.sin(t)
    data = tmp_path / "flat.csv"
    np.savetxt(data, np.column_stack([t, np.full(n, 3.0), y]), delimiter=",",
               header="time,valve,y", comments="")
    code, _, err = run(capsys, "train", "--data", str(data), "--inputs", "valve",
                       "--outputs", "y", "--output-lags", "1", "--out", str(tmp_path / "m.json"))
    assert_one_line_error(code, err, "flat.csv: regressor term valve(k-1) is constant (3)")
    assert not (tmp_path / "m.json").exists()


def test_train_constant_output_is_refused(tmp_path, capsys):
    """A constant output of a static map was trained and shown with a free-run fit of 100 %."""
    n = 200
    t = np.arange(n) * 0.01
    data = tmp_path / "flat.csv"
    np.savetxt(data, np.column_stack([t, np.sin(t), np.full(n, 5.0)]), delimiter=",",
               header="time,u,y", comments="")
    for lags in ([], ["--output-lags", "1"]):
        code, _, err = run(capsys, "train", "--data", str(data), "--inputs", "u",
                           "--outputs", "y", *lags, "--out", str(tmp_path / "m.json"))
        assert_one_line_error(code, err, "flat.csv: output y is constant (5) over the training "
                              "data; there is nothing to identify")
        assert not (tmp_path / "m.json").exists()


def test_train_refuses_a_record_given_twice_and_notes_unused_options(short_dir, tmp_path,
                                                                      capsys, monkeypatch):
    monkeypatch.chdir(short_dir)
    code, _, err = run(capsys, "train", "--data", "train.csv", "--data", "./train.csv",
                       "--inputs", "pedal_travel", "--outputs", "actuator_pressure",
                       "--out", str(tmp_path / "m.json"))
    assert_one_line_error(code, err, "--data ./train.csv: the same file as --data train.csv")
    assert not (tmp_path / "m.json").exists()
    # a static map: no free run to fit, and the simulation focus's options are not used
    code, _, err = run(capsys, "train", "--data", "train.csv", "--inputs", "pedal_travel",
                       "--outputs", "actuator_pressure", "--focus", "simulation",
                       "--window", "100", "--max-iter", "1", "--out", str(tmp_path / "m.json"))
    assert code == 0
    assert "note: --focus simulation: no output is fed back" in err
    assert "note: --window applies to the simulation focus only" in err


def test_library_errors_show_the_flag(tmp_path, capsys):
    """A library error names its argument (`sample_time`, `resample`, `out_dir`); the command
    line shows the flag that sets it."""
    jitter = tmp_path / "jitter.csv"
    jitter.write_text("time,pedal_travel,mc_pressure\n0,1,1\n0.001,1,1\n0.002,1,1\n"
                      "0.0035,1,1\n0.0045,1,1\n")
    code, _, err = run(capsys, "train", "--data", str(jitter), "--preset", "paper",
                       "--out", str(tmp_path / "m.json"))
    assert_one_line_error(code, err, "non-uniform sampling", "with --resample (a rate in Hz)")
    assert "`resample`" not in err
    uniform = tmp_path / "uniform.csv"
    uniform.write_text("time,pedal_travel,mc_pressure\n0,1,1\n0.001,1,1\n0.002,1,1\n")
    code, _, err = run(capsys, "train", "--data", str(uniform), "--preset", "paper",
                       "--sample-time", "0.002", "--out", str(tmp_path / "m.json"))
    assert_one_line_error(code, err, "differs from --sample-time (0.002 s)")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, _, err = run(capsys, "demo", "--out", str(blocker))
    assert_one_line_error(code, err, f"--out {blocker}: exists and is not a directory")


def test_train_bad_mfs(short_dir, tmp_path, capsys):
    # Checked by the argument parser (like every usage error): one line, exit code 2.
    with pytest.raises(SystemExit) as exc:
        main(["train", "--data", str(short_dir / "train.csv"), "--preset", "paper",
              "--mfs", "0", "--out", str(tmp_path / "m.json")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--mfs" in err
    assert not (tmp_path / "m.json").exists()


def test_resolve_mfs_is_the_library_rule_and_the_cli_names_mfs(tmp_path, capsys):
    from ebs_surrogate.cli.common import error_message
    from ebs_surrogate.errors import DataError
    from ebs_surrogate.identification.regressors import (
        default_mfs,
        make_structure,
        resolve_mfs,
    )

    actuator = make_structure(["plunger_cmd"], ["actuator_pressure", "actuator_volume"],
                              [1, 2], [1, 2])
    base = (3, 1, 4, 1, 1, 1)  # MFs as a preset gives them, 1 on the last two terms
    assert resolve_mfs(actuator, None, base=base) == base
    assert resolve_mfs(actuator, None) == default_mfs(actuator)
    # one number: on every term the preset partitions, else on every term
    n_terms = len(actuator.terms)
    assert resolve_mfs(actuator, [5], base=(3, 1, 4, 1, 1, 1)) == (5, 1, 5, 1, 1, 1)
    assert resolve_mfs(actuator, 2) == (2,) * n_terms
    assert resolve_mfs(actuator, list(range(1, n_terms + 1))) == tuple(range(1, n_terms + 1))
    with pytest.raises(DataError, match=f"^n_mfs: 2 values for {n_terms} regressor terms") as e:
        resolve_mfs(actuator, [2, 3])
    assert error_message(e.value).startswith(f"--mfs: 2 values for {n_terms} regressor terms")
    with pytest.raises(DataError, match="^n_mfs: membership functions must be >= 1"):
        resolve_mfs(actuator, [0])
    data = tmp_path / "d.csv"
    data.write_text("time,pedal_travel,mc_pressure,actuator_volume,actuator_pressure\n"
                    + "".join(f"{k / 1000:.3f},{k},1,2,3\n" for k in range(20)))
    code, _, err = run(capsys, "train", "--data", str(data), "--preset", "paper",
                       "--mfs", "2,3,4", "--out", str(tmp_path / "m.json"))
    assert_one_line_error(code, err, "--mfs: 3 values for 2 regressor terms",
                          "see train --list-terms")


def test_train_preset_and_inputs_conflict(short_dir, tmp_path, capsys):
    code, _, err = run(capsys, "train", "--data", str(short_dir / "train.csv"),
                       "--preset", "paper", "--inputs", "pedal_travel",
                       "--out", str(tmp_path / "m.json"))
    assert_one_line_error(code, err, "--preset")


def test_train_missing_file(tmp_path, capsys):
    code, _, err = run(capsys, "train", "--data", str(tmp_path / "nope.csv"), "--preset",
                       "paper", "--out", str(tmp_path / "m.json"))
    assert_one_line_error(code, err, "nope.csv")


def test_unknown_option_is_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--data", "x.csv", "--out", "m.json", "--bogus"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--bogus" in err


def test_evaluate_tampered_model(paper_model: Path, short_dir, tmp_path, capsys):
    doc = json.loads(paper_model.read_text())
    doc["version"] = 7
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    code, _, err = run(capsys, "evaluate", str(bad), str(short_dir / "val1.csv"))
    assert_one_line_error(code, err, "bad.json", "version")


def test_predict_missing_input_column(paper_model: Path, tmp_path, capsys):
    data = tmp_path / "d.csv"
    data.write_text("time,pedal_travel\n0.000,1\n0.001,2\n0.002,3\n")
    code, _, err = run(capsys, "predict", str(paper_model), str(data), "--out",
                       str(tmp_path / "p.csv"))
    assert_one_line_error(code, err, "model inputs: unknown signal `mc_pressure`; d.csv has")
    assert not (tmp_path / "p.csv").exists()


def test_export_missing_model(tmp_path, capsys):
    code, _, err = run(capsys, "export", str(tmp_path / "none.json"), "--out",
                       str(tmp_path / "x.fmu"))
    assert_one_line_error(code, err, "none.json")


def test_closed_loop_unknown_scenario(tmp_path, capsys):
    code, _, err = run(capsys, "closed-loop", "--plant", "physics", "--scenario", "nope",
                       "--out", str(tmp_path / "o"))
    assert_one_line_error(code, err, "nope")


def test_console_script_exit_code(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "ebs_surrogate.cli", "evaluate", str(tmp_path / "m.json"),
         str(tmp_path / "d.csv")],
        capture_output=True, text=True, check=False,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "m.json" in proc.stderr


@pytest.mark.slow
def test_closed_loop_regression_via_cli(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # --baseline alone: the shipped baselines, from anywhere
    code, out, _ = run(capsys, "closed-loop", "--plant", "physics", "--scenario", "step_small",
                       "--out", str(tmp_path / "ok"), "--baseline")
    assert code == 0 and "PASS" in out and "matches" in out
    # step_small runs 0.8 s at 1 kHz; the wall time is printed, not written
    # the real-time factor to 2 significant digits (a short run is not "0x real time")
    rtf = re.search(r"^  0\.8 s simulated in [0-9.e-]+ s \(([0-9.]+)x real time\)$", out, re.M)
    assert rtf and float(rtf.group(1)) > 0 and len(rtf.group(1).replace(".", "").strip("0")) <= 2
    assert "simulated" not in (tmp_path / "ok" / "metrics.json").read_text()
    names = sorted(p.name for p in (tmp_path / "ok").iterdir())
    assert names == ["metrics.json", "response.png", "result.csv"]
    header = (tmp_path / "ok" / "result.csv").read_text().splitlines()[0]
    assert header == "time,reference,plunger_cmd,actuator_pressure,actuator_volume"
    code, out, _ = run(capsys, "closed-loop", "--plant", "physics", "--scenario", "step_small",
                       "--out", str(tmp_path / "bad"), "--baseline", "--controller", "detuned")
    assert code == 1 and "regressed" in out


def test_library_errors_name_arguments_and_the_cli_names_flags(tmp_path, capsys):
    from ebs_surrogate.closedloop.job import run_closed_loop_job
    from ebs_surrogate.errors import FmuError

    missing = tmp_path / "none.fmu"
    with pytest.raises(FmuError, match=r"^plant .*none\.fmu: FMU not found") as info:
        run_closed_loop_job(str(missing), "step_small", tmp_path / "out")
    assert info.value.argument == "plant"
    code, _, err = run(capsys, "closed-loop", "--plant", str(missing), "--scenario", "step_small",
                       "--out", str(tmp_path / "out"))
    assert code == 2
    assert f"--plant {missing}: FMU not found" in err
    assert not (tmp_path / "out").exists()


def test_error_message_maps_the_named_argument_to_its_flag():
    from ebs_surrogate.cli.common import error_message
    from ebs_surrogate.errors import DataError, FmuError, naming_argument

    lead = DataError("plant x.fmu: FMU not found", argument="plant")
    assert error_message(lead) == "--plant x.fmu: FMU not found"
    quoted = DataError("a.csv: no `time`; pass `sample_time` in seconds", argument="sample_time")
    assert error_message(quoted) == "a.csv: no `time`; pass --sample-time in seconds"
    # only the named argument, only as a whole word or in backticks
    assert error_message(DataError("planted x", argument="plant")) == "planted x"
    assert error_message(DataError("`path` x", argument="path")) == "`path` x"  # no flag
    assert error_message(DataError("plant x")) == "plant x"
    # naming_argument tags untagged errors that start with the argument, and nothing else
    for text, expected in (("plant x.fmu: bad", "plant"), ("plant_map: bad", None),
                           ("planted: bad", None)):
        with pytest.raises(FmuError) as info, naming_argument("plant"):
            raise FmuError(text)
        assert info.value.argument == expected
    with pytest.raises(FmuError) as info, naming_argument("plant"):
        raise FmuError("plant x: bad", argument="reference")
    assert info.value.argument == "reference"


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--window", "0"], "argument --window: expected an integer >= 2, got '0'"),
        (["--window", "-5"], "argument --window: expected an integer >= 2"),
        (["--max-iter", "-1"], "argument --max-iter: expected an integer >= 0"),
        (["--output-lags", "0"], "argument --output-lags: lags must be >= 1, got '0'"),
        (["--input-lags", "1,,2"], "argument --input-lags: empty item in the comma-separated"),
    ],
)
def test_train_refuses_bad_numbers_up_front(short_dir, tmp_path, capsys, args, needle):
    # --window 0 used to build windows without end until the OS killed the process
    with pytest.raises(SystemExit) as exc:
        main(["train", "--data", str(short_dir / "train.csv"), "--inputs", "plunger_cmd",
              "--outputs", "actuator_volume", "--out", str(tmp_path / "m.json"), *args])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and needle in err
    assert not (tmp_path / "m.json").exists()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--output-lags", "1", "--term", "actuator_volume(k-1)"],
         "--term: the regressor term `actuator_volume(k-1)` appears twice"),
        (["--output-lags", "1", "--term", "brake_light(k-1)"],
         "--term: term `brake_light` is neither an input nor an output"),
        (["--output-lags", "1,2", "--input-lags", "1,2", "--mfs", "9"],
         "--mfs 9,9,9,9 gives 6561 rules (at most 4096)"),
        (["--output-lags", "1,2", "--window", "2"],
         "--window 2 must exceed the largest lag (2)"),
        # a 3000-character name made an FMU whose binary's file name was too long to write
        (["--output-lags", "1", "--name", "n" * 3000],
         "--name: the model name has 3000 characters, more than 200"),
        (["--output-lags", "1", "--name", "a\x07b"],
         "--name: the model name contains the control character '\\x07'"),
        # these said "signals appear twice among inputs and outputs: [...]" and "a model needs
        # at least one regressor term", naming no option
        (["--inputs", "plunger_cmd,plunger_cmd"], "--inputs: plunger_cmd named twice"),
        (["--outputs", "actuator_volume,actuator_volume"],
         "--outputs: actuator_volume named twice"),
        (["--outputs", "plunger_cmd"], "--inputs/--outputs: plunger_cmd in both"),
        (["--input-lags", ""], "--input-lags/--output-lags: no lags in either"),
        (["--input-lags", "", "--term", "plunger_cmd(k-1)"],
         "--input-lags/--output-lags: no lags in either"),
    ],
)
def test_train_structure_errors_name_the_option(short_dir, tmp_path, capsys, args, needle):
    code, _, err = run(capsys, "train", "--data", str(short_dir / "train.csv"), "--inputs",
                       "plunger_cmd", "--outputs", "actuator_volume",
                       "--out", str(tmp_path / "m.json"), *args)
    assert_one_line_error(code, err, needle)
    assert not (tmp_path / "m.json").exists()


def test_evaluate_and_predict_refuse_data_at_another_rate(paper_model: Path, short_dir: Path,
                                                          tmp_path, capsys):
    # the paper model runs at 1 kHz; its lags are samples
    for cmd in (["evaluate"], ["predict", "--out", str(tmp_path / "p.csv")]):
        code, _, err = run(capsys, *cmd[:1], str(paper_model), str(short_dir / "val1.csv"),
                           "--resample", "500", *cmd[1:])
        assert_one_line_error(code, err, "val1.csv: sample time 0.002 s differs from the "
                              "model's 0.001 s; resample the data to 1000 Hz (--resample)")
    assert not (tmp_path / "p.csv").exists()


def test_fit_table_keeps_long_names_apart():
    from ebs_surrogate.cli.train import fit_table

    fit = {"fit_percent": 90.0}
    recs = [{"data": f"plant_run_2024_{k}.csv", "outputs": {"pressure": fit},
             "one_step": {"pressure": fit}, "guarded_samples": 3,
             "arx": {"outputs": {"pressure": fit}, "one_step": {"pressure": fit},
                     "guarded_samples": 7}} for k in ("train", "check")]
    lines = fit_table(recs, {})
    assert lines[0].endswith("guard (ARX)")
    assert lines[1].split()[0] == "plant_run_2024_train.csv"
    assert lines[2].split()[0] == "plant_run_2024_check.csv"
    assert lines[1].endswith("3 (7)")


def test_evaluate_repeats_what_training_found_about_the_model(paper_model: Path, short_dir: Path,
                                                            tmp_path, capsys):
    import dataclasses

    from ebs_surrogate.identification.modelfile import save_model

    kept = ("training KEPT ITS UNTRAINED START (the grid partition with least-squares "
            "consequents): no iteration improved the cost it selects on")
    m = load_model(paper_model)
    assert m.metrics["model_verdicts"] == []  # a trained model file carries the key
    model = tmp_path / "m.json"
    save_model(dataclasses.replace(m, metrics={**m.metrics, "verdicts": [kept, "other"],
                                               "model_verdicts": [kept]}), model)
    code, out, _ = run(capsys, "evaluate", str(model), str(short_dir / "val1.csv"),
                       "--json", str(tmp_path / "r.json"))
    assert code == 0
    assert f"WARNING: {kept}" in out and "other" not in out
    assert json.loads((tmp_path / "r.json").read_text())["model_verdicts"] == [kept]

    # A file written before the key existed: picked out of its verdicts and closed-loop check.
    loop = "in closed loop its pressure falls below -1 bar"
    legacy = {k: v for k, v in m.metrics.items() if k != "model_verdicts"}
    legacy.update(verdicts=[kept, "other", loop], closed_loop_check={"verdicts": [loop]})
    save_model(dataclasses.replace(m, metrics=legacy), model)
    code, out, _ = run(capsys, "evaluate", str(model), str(short_dir / "val1.csv"),
                       "--json", str(tmp_path / "r.json"))
    assert code == 0 and f"WARNING: {loop}" in out and "other" not in out
    assert json.loads((tmp_path / "r.json").read_text())["model_verdicts"] == [kept, loop]


def test_an_excursion_of_a_signal_with_a_large_offset_tells_its_ends_apart():
    from ebs_surrogate.cli.train import excursion_lines

    offset = {"term": "u(k-1)", "min": 99991.23, "max": 100009.87, "lower": 99992.5,
              "upper": 100008.1, "below": 0.01, "above": 0.02, "beyond": 0.1}
    [line] = excursion_lines({"data": "d.csv", "excursions": [offset]})
    assert "99991.23 to 100009.87 in d.csv, trained on 99992.5 to 100008.1" in line
    plain = {**offset, "min": -8.8412, "max": 3.1, "lower": -5.99, "upper": 3.83}
    assert "-8.841 to 3.1 in d.csv" in excursion_lines({"data": "d.csv",
                                                        "excursions": [plain]})[0]


def test_export_terminated_leaves_no_build_folder(tmp_path, capsys, monkeypatch):
    """SIGTERM during the build unwinds: exit 143, no hidden temp folder, no FMU, and the
    previous SIGTERM handler is back."""
    import os
    import signal

    from pythonfmu import FmuBuilder

    from ebs_surrogate.identification.modelfile import save_model
    from tests.test_narx import dynamic_model

    save_model(dynamic_model(1), tmp_path / "m.json")

    def terminated(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGTERM)
        raise AssertionError("SIGTERM did not interrupt the build")

    monkeypatch.setattr(FmuBuilder, "build_FMU", staticmethod(terminated))
    before = signal.getsignal(signal.SIGTERM)
    assert main(["export", str(tmp_path / "m.json"), "--out", str(tmp_path / "m.fmu")]) == 143
    assert "export: terminated" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]
    assert signal.getsignal(signal.SIGTERM) is before
    from ebs_surrogate import interrupts

    interrupts.raise_pending()  # the signal is forgotten with the command: nothing raised here


def _first_order_csv(path: Path, pole: float) -> Path:
    """``y(k) = pole y(k-1) + (1 - pole) tanh(2 u(k-1))`` under held random levels of ``u``."""
    rng = np.random.default_rng(3)
    n = 2000
    u = np.repeat(rng.uniform(-1.0, 1.0, n // 40), 40)
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = pole * y[k - 1] + (1.0 - pole) * np.tanh(2.0 * u[k - 1])
    y += 0.002 * rng.standard_normal(n)
    write_csv(Dataset(np.arange(n) * 0.01, {"u": u, "y": y}, {"u": "", "y": ""}), path)
    return path


def test_train_says_when_a_static_map_leaves_out_the_outputs_dynamics(tmp_path, capsys):
    slow = _first_order_csv(tmp_path / "slow.csv", 0.9)
    code, out, _ = run(capsys, "train", "--data", str(slow), "--inputs", "u", "--outputs", "y",
                       "--out", str(tmp_path / "static.json"))
    assert code == 0
    note = [line for line in out.splitlines() if line.startswith("note: no output is fed back")]
    assert len(note) == 1 and "--output-lags 1" in note[0] and "y(k-1) fed back" in note[0]
    # with the output fed back, and for a process without dynamics of its own, no note
    code, out, _ = run(capsys, "train", "--data", str(slow), "--inputs", "u", "--outputs", "y",
                       "--output-lags", "1", "--out", str(tmp_path / "narx.json"))
    assert code == 0 and "no output is fed back" not in out
    static = _first_order_csv(tmp_path / "static.csv", 0.0)
    code, out, _ = run(capsys, "train", "--data", str(static), "--inputs", "u", "--outputs", "y",
                       "--out", str(tmp_path / "map.json"))
    assert code == 0 and "no output is fed back" not in out


@pytest.mark.parametrize("controller, code", [("nominal", 0), ("detuned", 1)])
def test_a_closed_stdout_does_not_stop_a_command(physics_fmu, tmp_path, controller, code):
    """``ebs-surrogate test ... | head -1``: the suite runs to its end, writes summary.json and
    the JUnit report and exits with its own code (it ended with ``error: Broken pipe``, exit
    2 and no report)."""
    scenarios = ["step_small", "step_100bar", "hold_50bar"]
    for read_lines in (1, 0):  # like `| head -1`, and a reader gone before the first line
        out, junit = tmp_path / f"out{read_lines}", tmp_path / f"j{read_lines}.xml"
        argv = [sys.executable, "-m", "ebs_surrogate.cli", "test", "--plant", str(physics_fmu),
                "--controller", controller, "--out", str(out), "--junit", str(junit)]
        for sc in scenarios:
            argv += ["--scenario", sc]
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                cwd=tmp_path, text=True)
        assert proc.stdout is not None and proc.stderr is not None
        first = [proc.stdout.readline() for _ in range(read_lines)]
        proc.stdout.close()
        err = proc.stderr.read()
        assert proc.wait(timeout=600) == code, err
        assert "Broken pipe" not in err and "Traceback" not in err and "Exception" not in err
        assert all(line.startswith(("PASS  step_small", "FAIL  step_small")) for line in first)
        summary = json.loads((out / "summary.json").read_text())
        assert [r["scenario"] for r in summary["scenarios"]] == scenarios
        assert junit.read_text().count("<testcase ") == len(scenarios)
    # one place for every command: closed-loop too
    proc = subprocess.Popen([sys.executable, "-m", "ebs_surrogate.cli", "closed-loop",
                             "--plant", str(physics_fmu), "--controller", controller,
                             "--scenario", "step_small", "--out", str(tmp_path / "cl")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=tmp_path,
                            text=True)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read()
    assert proc.wait(timeout=600) == code, err
    assert not err.strip() and (tmp_path / "cl" / "metrics.json").is_file()


def test_predict_and_evaluate_start_from_the_record_or_as_an_fmu_does(tmp_path, capsys):
    # A record cut from the middle of the model's own run: `predict` reproduces it bit for bit
    # (the record's first samples are the state) and `evaluate` scores 100 %; with
    # `--start initial` the first output samples are held before the start, as an FMU starts.
    from ebs_surrogate.identification.modelfile import save_model
    from ebs_surrogate.runtime.narx import simulate
    from tests.test_narx import dynamic_model

    model = dynamic_model(1)
    save_model(model, tmp_path / "m.json")
    u = 0.8 * np.sin(np.arange(500) * 0.05)
    Y, _ = simulate(model, u[:, None], y0=[0.3, -0.2])
    cut = slice(200, 500)
    write_csv(Dataset(np.arange(300) * model.sample_time,
                      {"u": u[cut], "y1": Y[cut, 0], "y2": Y[cut, 1]}), tmp_path / "rec.csv",
              exact=True)
    rec = read_csv(tmp_path / "rec.csv")
    measured = np.column_stack([rec["y1"], rec["y2"]])
    preds = {}
    for start in ("record", "initial"):
        out = tmp_path / f"{start}.csv"
        code, _, _ = run(capsys, "predict", str(tmp_path / "m.json"), str(tmp_path / "rec.csv"),
                         "--out", str(out), "--start", start)
        assert code == 0
        ds = read_csv(out)
        preds[start] = np.column_stack([ds["y1"], ds["y2"]])
        code, _, _ = run(capsys, "evaluate", str(tmp_path / "m.json"),
                         str(tmp_path / "rec.csv"), "--start", start,
                         "--json", str(tmp_path / f"{start}.json"))
        assert code == 0
    np.testing.assert_array_equal(preds["record"], measured)
    held, _ = free_run(model, rec, y0=measured[0])
    np.testing.assert_array_equal(preds["initial"], held)
    assert np.abs(held - measured).max() > 1e-6
    fits = {s: json.loads((tmp_path / f"{s}.json").read_text())["outputs"]["y1"]["fit_percent"]
            for s in ("record", "initial")}
    assert fits["record"] == 100.0 and fits["initial"] < 100.0


def test_predict_start_record_needs_the_output_columns(tmp_path, capsys):
    from ebs_surrogate.identification.modelfile import save_model
    from tests.test_narx import dynamic_model

    save_model(dynamic_model(1), tmp_path / "m.json")
    write_csv(Dataset(np.arange(50) * 0.001, {"u": np.zeros(50)}), tmp_path / "u.csv")
    argv = ["predict", str(tmp_path / "m.json"), str(tmp_path / "u.csv"),
            "--out", str(tmp_path / "p.csv")]
    code, _, err = run(capsys, *argv, "--start", "record")
    assert_one_line_error(code, err, "--start record", "`y1`", "u.csv has: u")
    assert not (tmp_path / "p.csv").exists()
    code, out, _ = run(capsys, *argv)  # the default: the model's initial outputs
    assert code == 0 and "wrote" in out


def test_train_with_a_record_at_rest_prints_constant_fits(short_dir, tmp_path, capsys):
    # The fit table read the model's stored metrics, where an undefined fit is null, and
    # crashed on it (TypeError from the ARX baseline) after the model was written.
    lines = (short_dir / "train.csv").read_text().splitlines()
    held = lines[len(lines) // 2].split(",")  # a state in motion, held: the model drifts
    held[lines[0].split(",").index("actuator_volume")] = "0.5"  # its mean is exactly 0.5
    rows = [",".join([repr(i * 0.001), *held[1:]]) for i in range(300)]
    (tmp_path / "rest.csv").write_text("\n".join([lines[0], *rows]) + "\n")
    code, out, err = run(capsys, "train", "--data", str(short_dir / "train.csv"),
                         "--data", str(tmp_path / "rest.csv"), "--inputs", "plunger_cmd",
                         "--outputs", "actuator_volume", "--output-lags", "1",
                         "--max-iter", "3", "--sim-max-iter", "2",
                         "--out", str(tmp_path / "m.json"))
    assert code == 0, err
    row = next(x for x in out.splitlines() if x.strip().startswith("rest.csv"))
    assert row.split()[2:6] == ["constant"] * 4


def test_predict_and_evaluate_refuse_a_record_that_is_all_state(tmp_path, capsys):
    # A record no longer than the model's largest lag is all initial state: `predict` used to
    # fall back to the FMU's start without a word, `evaluate` named only the file's base name.
    from ebs_surrogate.identification.modelfile import save_model
    from tests.test_narx import dynamic_model

    model = dynamic_model()
    assert model.structure.max_lag == 2
    save_model(model, tmp_path / "m.json")
    (tmp_path / "sub").mkdir()
    rec = tmp_path / "sub" / "r2.csv"
    write_csv(Dataset(np.arange(2) * model.sample_time,
                      {"u": [0.1, 0.2], "y1": [0.3, 0.4], "y2": [-0.2, -0.1]}), rec)
    base = ["predict", str(tmp_path / "m.json"), str(rec), "--out", str(tmp_path / "p.csv")]
    for start, option in ((["--start", "record"], "--start record"),
                          ([], "the record start (the default)")):
        code, _, err = run(capsys, *base, *start)
        assert_one_line_error(code, err, str(rec), "2 samples", option, "--start initial")
        assert not (tmp_path / "p.csv").exists()
    code, _, err = run(capsys, "evaluate", str(tmp_path / "m.json"), str(rec))
    assert_one_line_error(code, err, f"{rec}: 2 samples", "largest lag is 2")
    code, out, _ = run(capsys, *base, "--start", "initial")
    assert code == 0 and (tmp_path / "p.csv").is_file()


def test_train_refuses_a_record_no_longer_than_the_largest_lag(short_dir, tmp_path, capsys):
    # A --validation record of max_lag rows ended in a traceback from the output-error
    # windows (`max() arg is an empty sequence`), exit 1.
    head = tmp_path / "head3.csv"
    head.write_text("".join((short_dir / "val1.csv").read_text().splitlines(True)[:4]))
    code, _, err = run(capsys, "train", "--data", str(short_dir / "train.csv"),
                       "--validation", str(head), "--inputs", "plunger_cmd",
                       "--outputs", "actuator_volume", "--output-lags", "1,3",
                       "--out", str(tmp_path / "m.json"))
    assert_one_line_error(code, err, f"--validation {head}: 3 samples", "largest lag is 3")
    assert not (tmp_path / "m.json").exists()


def test_train_with_a_short_extra_record_writes_the_model_and_exits_0(short_dir, tmp_path,
                                                                      capsys):
    # An extra --data record of max_lag + 1 rows is too short for the dead-time note's longest
    # delay; the note raised after the model was written (exit 2 with the file on disk).
    head = tmp_path / "head4.csv"
    head.write_text("".join((short_dir / "val1.csv").read_text().splitlines(True)[:5]))
    code, out, err = run(capsys, "train", "--data", str(short_dir / "train.csv"),
                         "--data", str(head), "--inputs", "plunger_cmd",
                         "--outputs", "actuator_volume", "--output-lags", "1,3",
                         "--mfs", "2,1,1", "--max-iter", "3", "--sim-max-iter", "2",
                         "--out", str(tmp_path / "m.json"))
    assert code == 0, err
    assert "error" not in err and "wrote" in out and (tmp_path / "m.json").is_file()
