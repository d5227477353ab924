"""The data path from the outside: files fed to ``generate``, ``train``, ``predict`` and
``evaluate`` (CSV, MDF4), their options, and the output files those commands write."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.data import read_csv, write_csv
from tests.test_cli import assert_one_line_error, run
from tests.test_holdout import _first_order


@pytest.fixture(scope="module")
def sim(tmp_path_factory) -> dict[str, Path]:
    """A small simulated system: training and validation CSV files and a model trained on them."""
    root = tmp_path_factory.mktemp("sim")
    train = write_csv(_first_order(1500, 1), root / "train.csv")
    val = write_csv(_first_order(800, 2), root / "val.csv")
    model = root / "model.json"
    code = main(["train", "--data", str(train), "--inputs", "u", "--outputs", "y",
                 "--output-lags", "1", "--max-iter", "3", "--sim-max-iter", "2",
                 "--out", str(model)])
    assert code == 0
    return {"root": root, "train": train, "val": val, "model": model}


# -- an output file that is an input file -------------------------------------------------------


@pytest.mark.parametrize("command", ["predict", "evaluate"])
@pytest.mark.parametrize("target", ["model", "data"])
def test_predict_and_evaluate_refuse_to_write_over_their_model_or_data(sim, tmp_path, capsys,
                                                                      command, target):
    model, data = tmp_path / "m.json", tmp_path / "d.csv"
    model.write_bytes(sim["model"].read_bytes())
    data.write_bytes(sim["val"].read_bytes())
    before = {p: p.read_bytes() for p in (model, data)}
    (tmp_path / "sub").mkdir()
    # spelt another way than the input, through a `..`
    out = str(tmp_path / "sub" / ".." / (model if target == "model" else data).name)
    option = "--out" if command == "predict" else "--json"
    code, _, err = run(capsys, command, str(model), str(data), option, out)
    assert_one_line_error(code, err, option, "is the input file")
    assert {p: p.read_bytes() for p in (model, data)} == before


def test_train_refuses_to_write_the_model_over_a_data_file(sim, tmp_path, capsys):
    data, val = tmp_path / "d.csv", tmp_path / "v.csv"
    data.write_bytes(sim["train"].read_bytes())
    val.write_bytes(sim["val"].read_bytes())
    link = tmp_path / "link.csv"
    link.symlink_to(val)
    code, _, err = run(capsys, "train", "--data", str(data), "--validation", str(val),
                       "--inputs", "u", "--outputs", "y", "--output-lags", "1", "--out", str(link))
    assert_one_line_error(code, err, "--out", "is the input file")
    assert val.read_bytes() == sim["val"].read_bytes()


# -- MDF4 files with channels of any name ---------------------------------------------------------


def _mdf_from_csv(csv: Path, path: Path) -> Path:
    """The columns of a CSV file as an MDF4 file: `u` in one channel group at the file's rate,
    `y` in another at 4 times the rate (interpolated), plus an unrelated channel."""
    asammdf = pytest.importorskip("asammdf")
    ds = read_csv(csv)
    fine = np.arange(4 * (ds.n_samples - 1) + 1) * ds.sample_time / 4
    mdf = asammdf.MDF(version="4.10")
    mdf.append([asammdf.Signal(ds["u"], ds.time, name="u", unit="V"),
                asammdf.Signal(np.arange(ds.n_samples, dtype=np.int32), ds.time, name="counter")])
    mdf.append([asammdf.Signal(np.interp(fine, ds.time, ds["y"]), fine, name="y", unit="m")])
    mdf.save(path, overwrite=True)
    mdf.close()
    return path


def test_evaluate_predict_and_train_read_mdf_channels_of_any_name(sim, tmp_path, capsys):
    mf4 = _mdf_from_csv(sim["val"], tmp_path / "val.mf4")
    code, out, err = run(capsys, "evaluate", str(sim["model"]), str(mf4), "--resample", "100")
    assert code == 0, err
    code, out_csv, _ = run(capsys, "evaluate", str(sim["model"]), str(sim["val"]))
    # the same fit table as of the CSV file (the MDF4 file's y is the CSV's, interpolated)
    assert out.splitlines()[2].replace("val.mf4", "val.csv") == out_csv.splitlines()[2]
    code, _, err = run(capsys, "predict", str(sim["model"]), str(mf4), "--resample", "100",
                       "--out", str(tmp_path / "p.csv"))
    assert code == 0, err
    code, _, err = run(capsys, "train", "--data", str(mf4), "--resample", "100", "--inputs", "u",
                       "--outputs", "y", "--output-lags", "1", "--max-iter", "1",
                       "--sim-max-iter", "0", "--out", str(tmp_path / "m.json"))
    assert code == 0, err


def test_an_mdf_file_without_a_model_signal_is_refused_naming_the_channel(sim, tmp_path,
                                                                           capsys):
    mf4 = tmp_path / "u_only.mf4"
    asammdf = pytest.importorskip("asammdf")
    ds = read_csv(sim["val"])
    mdf = asammdf.MDF(version="4.10")
    mdf.append([asammdf.Signal(ds["u"], ds.time, name="u")])
    mdf.save(mf4, overwrite=True)
    mdf.close()
    code, _, err = run(capsys, "evaluate", str(sim["model"]), str(mf4), "--resample", "100")
    assert_one_line_error(code, err, "u_only.mf4", "channel `y` not found")
    # predict needs only the inputs: the free run starts from the model's initial outputs
    code, _, err = run(capsys, "predict", str(sim["model"]), str(mf4), "--resample", "100",
                       "--out", str(tmp_path / "p.csv"))
    assert code == 0, err


# -- generate ------------------------------------------------------------------------------------


@pytest.mark.parametrize("command", ["generate", "demo"])
def test_a_negative_seed_is_refused_before_any_folder_is_made(tmp_path, capsys, command):
    out = tmp_path / "out"
    code, _, err = run(capsys, command, "--seed", "-1", "--out", str(out))
    assert_one_line_error(code, err, "--seed", "-1")
    assert not out.exists()


def test_generate_into_a_file_is_refused_before_the_data_are_made(tmp_path, capsys):
    target = tmp_path / "train.csv"
    target.write_text("keep me\n")
    code, _, err = run(capsys, "generate", "--seed", "0", "--out", str(target))
    assert_one_line_error(code, err, "--out", "not a directory")
    assert target.read_text() == "keep me\n"


# -- values too large for the arithmetic ---------------------------------------------------------


@pytest.mark.parametrize("value", ["1e200", "-1.7e308"])
def test_train_and_evaluate_refuse_a_value_too_large_to_fit(sim, tmp_path, capsys, value):
    lines = sim["train"].read_text().splitlines()
    cells = lines[4].split(",")
    lines[4] = ",".join([*cells[:-1], value])
    bad = tmp_path / "spike.csv"
    bad.write_text("\n".join(lines) + "\n")
    # before: a LinAlgError traceback from training, an overflow warning and "diverged" fits
    # from evaluate
    code, _, err = run(capsys, "train", "--data", str(bad), "--inputs", "u", "--outputs", "y",
                       "--output-lags", "1", "--out", str(tmp_path / "m.json"))
    assert_one_line_error(code, err, "spike.csv", "column `y` row 5", "larger in magnitude")
    code, _, err = run(capsys, "evaluate", str(sim["model"]), str(bad))
    assert_one_line_error(code, err, "spike.csv", "column `y` row 5", value)


def test_an_mdf_channel_with_a_value_too_large_is_refused(tmp_path):
    from ebs_surrogate.data import read_mdf
    from ebs_surrogate.errors import DataError

    asammdf = pytest.importorskip("asammdf")
    t = np.arange(10) * 0.01
    mdf = asammdf.MDF(version="4.10")
    mdf.append([asammdf.Signal(np.where(np.arange(10) == 6, 1e120, 1.0), t, name="p")])
    mdf.save(tmp_path / "p.mf4", overwrite=True)
    mdf.close()
    with pytest.raises(DataError, match="channel `p` sample 6: larger in magnitude than 1e"):
        read_mdf(tmp_path / "p.mf4", ["p"], rate=100)


def test_an_excursion_far_beyond_the_training_range_is_printed_in_powers_of_ten(sim, tmp_path,
                                                                               capsys):
    lines = sim["val"].read_text().splitlines()
    cells = lines[4].split(",")
    lines[4] = ",".join([*cells[:-1], "1e100"])
    bad = tmp_path / "spike.csv"
    bad.write_text("\n".join(lines) + "\n")
    code, out, err = run(capsys, "evaluate", str(sim["model"]), str(bad))
    assert code == 0, err
    [line] = [ln for ln in out.splitlines() if "of the span outside" in ln]
    # was "at most 5207965...(100 digits)...0.0 % of the span outside"
    assert re.search(r"at most \d\.\d\de\+\d+ % of the span outside", line), line


# -- fits that are undefined -----------------------------------------------------------------------


def test_a_record_whose_output_never_changes_is_not_called_diverged_or_negative(sim, tmp_path,
                                                                               capsys):
    rest = tmp_path / "rest.csv"
    rest.write_text("time,u,y\n" + "".join(f"{k / 100:.6f},0,0\n" for k in range(300)))
    code, out, err = run(capsys, "evaluate", str(sim["model"]), str(rest), "--json",
                         str(tmp_path / "e.json"))
    assert code == 0, err
    row = out.splitlines()[2].split()
    assert row[:2] == ["rest.csv", "y"] and row[2:6] == ["constant"] * 4, out
    assert "diverged" not in out and "negative fit" not in out, out
    assert "y never changes on rest.csv: the fit % (the error against the output's variation) " \
        "is undefined there (RMSE: y " in out
    # the JSON keeps the numbers: no fit, a finite RMSE
    doc = json.loads((tmp_path / "e.json").read_text())
    assert doc["outputs"]["y"]["fit_percent"] is None and doc["outputs"]["y"]["rmse"] < 0.1


def test_the_manifest_names_each_file_as_it_is_written(tmp_path):
    from ebs_surrogate.data import write_manifest

    ds = _first_order(20, 0)
    doc = json.loads(write_manifest(tmp_path, {"train": ds, "log.mf4": ds}).read_text())
    assert sorted(doc["files"]) == ["log.mf4", "train.csv"]


# -- sample times ----------------------------------------------------------------------------------


def test_resample_does_not_hide_a_time_column_that_contradicts_the_sample_time(sim, tmp_path,
                                                                              capsys):
    # val.csv is sampled at 100 Hz; --sample-time and a manifest claim 500 Hz
    code, _, err = run(capsys, "evaluate", str(sim["model"]), str(sim["val"]), "--resample",
                       "100", "--sample-time", "0.002")
    assert_one_line_error(code, err, "val.csv", "column `time`", "differs from --sample-time")
    (tmp_path / "val.csv").write_bytes(sim["val"].read_bytes())
    (tmp_path / "manifest.json").write_text('{"sample_time": 0.002}')
    code, _, err = run(capsys, "evaluate", str(sim["model"]), str(tmp_path / "val.csv"),
                       "--resample", "100")
    assert_one_line_error(code, err, "val.csv", "column `time`", "manifest.json")


def test_predict_writes_mdf4_for_an_mf4_name(sim, tmp_path, capsys):
    from ebs_surrogate.data import read_mdf

    pytest.importorskip("asammdf")
    code, _, err = run(capsys, "predict", str(sim["model"]), str(sim["val"]), "--out",
                       str(tmp_path / "p.csv"))
    assert code == 0, err
    code, _, err = run(capsys, "predict", str(sim["model"]), str(sim["val"]), "--out",
                       str(tmp_path / "p.mf4"))
    assert code == 0, err
    # it was the CSV text under an .mf4 name
    assert not (tmp_path / "p.mf4").read_bytes().startswith(b"time,")
    back, csv = read_mdf(tmp_path / "p.mf4", ["y"], rate=100), read_csv(tmp_path / "p.csv")
    np.testing.assert_array_equal(back["y"], csv["y"])


def test_an_empty_output_name_is_refused(sim, capsys):
    code, _, err = run(capsys, "predict", str(sim["model"]), str(sim["val"]), "--out", "")
    assert_one_line_error(code, err, "--out: empty file name")


@pytest.mark.parametrize("argv", [
    ["generate"], ["closed-loop", "--plant", "physics", "--scenario", "step_100bar"],
    ["test", "--plant", "physics"], ["fidelity", "--plant", "FMU"]])
def test_an_empty_output_folder_is_refused(argv, tmp_path, capsys, monkeypatch, request):
    """``Path("")`` is the current folder: an empty --out (an unset shell variable) wrote there."""
    if "FMU" in argv:
        argv = [str(request.getfixturevalue("physics_fmu")) if a == "FMU" else a for a in argv]
    monkeypatch.chdir(tmp_path)
    code, _, err = run(capsys, *argv, "--out", "")
    assert_one_line_error(code, err, "--out: empty folder name")
    assert list(tmp_path.iterdir()) == []


def test_a_model_fitted_to_fewer_samples_than_parameters_is_called_untrustworthy(tmp_path,
                                                                                 capsys):
    # 2 regression rows for a 4-rule model of 20 parameters: it reproduced them exactly and
    # train reported a 100 % fit without a word
    tiny = write_csv(_first_order(1500, 1).slice(24, 27), tmp_path / "tiny.csv")
    code, out, err = run(capsys, "train", "--data", str(tiny), "--inputs", "u", "--outputs", "y",
                         "--output-lags", "1", "--strict", "--out", str(tmp_path / "m.json"))
    assert code == 1, err
    assert "WARNING: the training records give 2 samples to fit 20 parameters" in out


def test_a_model_no_iteration_trained_is_called_untrained_and_fails_strict(sim, tmp_path,
                                                                            capsys):
    """--max-iter 0 --sim-max-iter 0 wrote the untrained start with no word, and --strict
    accepted it; evaluate --strict now fails such a model too (evaluate alone reports it)."""
    path = tmp_path / "m.json"
    code, out, err = run(capsys, "train", "--data", str(sim["train"]), "--inputs", "u",
                         "--outputs", "y", "--output-lags", "1", "--max-iter", "0",
                         "--sim-max-iter", "0", "--strict", "--out", str(path))
    assert code == 1, err
    assert ("WARNING: training KEPT ITS UNTRAINED START (the grid partition with least-squares "
            "consequents): --max-iter 0 and --sim-max-iter 0 let no iteration run") in out
    code, out, _ = run(capsys, "evaluate", str(path), str(sim["val"]))
    assert code == 0 and "KEPT ITS UNTRAINED START" in out
    code, _, err = run(capsys, "evaluate", str(path), str(sim["val"]), "--strict")
    assert code == 1 and "evaluate: --strict:" in err
    code, _, _ = run(capsys, "evaluate", str(sim["model"]), str(sim["val"]), "--strict")
    assert code == 0  # a trained model with no verdict passes


def test_a_term_recorded_at_a_few_levels_gets_one_mf_or_is_reported(tmp_path, capsys):
    """A heater held at 11 power levels: the default 2-MF static map fitted them and swung to
    its guard bounds between them on a test record (-130 %), and train said nothing. The
    default now gives such a term 1 MF (and says so); 2 MFs asked for are reported and fail
    --strict."""
    rng = np.random.default_rng(3)
    levels = np.repeat(rng.uniform(1500.0, 2900.0, 11), 300)
    y = 300.0 + 0.1 * levels + 20.0 * np.tanh((levels - 2200.0) / 300.0)
    y = y + rng.normal(0.0, 0.5, y.size)
    rows = [f"{k * 0.1:.1f},{u:.6f},{v:.6f}" for k, (u, v) in enumerate(zip(levels, y,
                                                                          strict=True))]
    (tmp_path / "held.csv").write_text("time,power,temp\n" + "\n".join(rows) + "\n")
    base = ["train", "--data", str(tmp_path / "held.csv"), "--inputs", "power", "--outputs",
            "temp", "--out", str(tmp_path / "m.json")]
    code, out, _ = run(capsys, *base, "--mfs", "2", "--strict")
    assert code == 1
    assert re.search(r"WARNING: the training records fill only \d+ % of the range of "
                     r"`power\(k-1\)` \(11 distinct values\), which has 2 MFs", out)
    code, out, _ = run(capsys, *base)
    assert code == 0 and "fill only" not in out  # affine in the term: the gaps do not matter
    assert re.search(r"note: 1 MF by default on power\(k-1\) \(\d+ %\)", out)
    assert "MFs 1 (1 rule)" in out
    code, out, _ = run(capsys, *base, "--list-terms")
    assert re.search(r"power\(k-1\) +default MFs 1", out)


def test_train_names_the_input_delay_of_a_process_with_dead_time(tmp_path, capsys):
    """u acts on y after 7 samples: u(k-1), the default, carries nothing of it; the note names
    --input-lags 7 (an ARX delay estimate), and is gone once the structure has it."""
    rng = np.random.default_rng(5)
    u = np.repeat(rng.uniform(-1.0, 1.0, 250), 20)
    y = np.zeros(u.size)
    for k in range(7, u.size):
        y[k] = 0.85 * y[k - 1] + 0.3 * np.tanh(1.5 * u[k - 7])
    y = y + rng.normal(0.0, 0.01, y.size)
    rows = [f"{a:.9g},{b:.9g}" for a, b in zip(u, y, strict=True)]
    (tmp_path / "dt.csv").write_text("u,y\n" + "\n".join(rows) + "\n")
    base = ["train", "--data", str(tmp_path / "dt.csv"), "--inputs", "u", "--outputs", "y",
            "--sample-time", "1", "--out", str(tmp_path / "m.json")]
    code, out, _ = run(capsys, *base, "--output-lags", "1")
    assert code == 0
    assert re.search(r"note: a linear ARX with u\(k-7\) in place of the inputs at lag 1 fits "
                     r"the training data [\d.]+ % in free run against [\d.]+ %: if the process "
                     r"has a dead time, train with --input-lags 7 \(or 7,8\)", out)
    code, out, _ = run(capsys, *base, "--output-lags", "1", "--input-lags", "7")
    assert code == 0 and "--input-lags" not in out
    code, out, _ = run(capsys, *base)  # a static map: the feedback note's case, not this one
    assert "in place of the inputs" not in out


# -- memory ----------------------------------------------------------------------------------------


def test_a_resample_rate_that_would_exhaust_memory_is_refused(sim, tmp_path, capsys):
    # was a numpy MemoryError traceback (149 GiB for the grid), or "Maximum allowed size
    # exceeded" for --resample 1e30
    for rate in ("1e9", "1e30"):
        code, _, err = run(capsys, "predict", str(sim["model"]), str(sim["val"]), "--resample",
                           rate, "--out", str(tmp_path / "p.csv"))
        assert_one_line_error(code, err, "val.csv: --resample", "samples, more than 1e+08")
    assert not (tmp_path / "p.csv").exists()


def test_running_out_of_memory_is_one_line_not_a_traceback(sim, tmp_path, capsys, monkeypatch):
    import ebs_surrogate.data.readers as readers

    def exhausted(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(readers, "read_csv", exhausted)
    code, _, err = run(capsys, "evaluate", str(sim["model"]), str(sim["val"]))
    assert_one_line_error(code, err, "evaluate: error: out of memory")


@pytest.mark.parametrize("sample_time", ["1e-12", "1e7"])
def test_train_refuses_a_sample_time_its_model_file_could_not_hold(tmp_path, capsys, sample_time):
    # it wrote a model that evaluate, predict and export then refused to load
    ds = _first_order(300, 1)
    rows = [f"{u:.9g},{y:.9g}" for u, y in zip(ds["u"], ds["y"], strict=True)]
    (tmp_path / "a.csv").write_text("u,y\n" + "\n".join(rows) + "\n")
    out = tmp_path / "m.json"
    code, _, err = run(capsys, "train", "--data", str(tmp_path / "a.csv"), "--sample-time",
                       sample_time, "--inputs", "u", "--outputs", "y", "--output-lags", "1",
                       "--out", str(out))
    assert_one_line_error(code, err, "a.csv: sample time", "outside the 1e-09 to 1e+06 s")
    assert not out.exists()


# -- units -----------------------------------------------------------------------------------------


def _with_unit(path: Path, folder: Path, unit: str, scale: float) -> Path:
    """``path``'s u, y with y scaled by ``scale``, in ``folder`` with a manifest giving y's unit."""
    folder.mkdir()
    ds = read_csv(path)
    rows = [f"{t:.6f},{u:.9g},{float(y * scale)!r}" for t, u, y in zip(ds.time, ds["u"], ds["y"],
                                                                 strict=True)]
    (folder / path.name).write_text("time,u,y\n" + "\n".join(rows) + "\n")
    (folder / "manifest.json").write_text(json.dumps({"signals": {"y": {"unit": unit}}}))
    return folder / path.name


def test_a_record_in_other_units_than_the_model_is_converted_or_refused(sim, tmp_path, capsys):
    metres = _with_unit(sim["train"], tmp_path / "m", "m", 1.0)
    model = tmp_path / "model.json"
    code, _, err = run(capsys, "train", "--data", str(metres), "--inputs", "u", "--outputs", "y",
                       "--output-lags", "1", "--max-iter", "3", "--sim-max-iter", "2",
                       "--out", str(model))
    assert code == 0, err
    same = _with_unit(sim["val"], tmp_path / "same", "m", 1.0)
    milli = _with_unit(sim["val"], tmp_path / "mm", "mm", 1000.0)
    code, out_m, _ = run(capsys, "evaluate", str(model), str(same))
    code, out_mm, err = run(capsys, "evaluate", str(model), str(milli))
    # was a fit of 0.03 % and an RMSE of 622.8 "m": the millimetres were read as metres
    assert code == 0 and out_mm.splitlines()[2] == out_m.splitlines()[2], out_mm + err
    # a unit of another quantity is refused, for evaluate and for a second training record
    kelvin = _with_unit(sim["val"], tmp_path / "k", "degC", 1.0)
    code, _, err = run(capsys, "evaluate", str(model), str(kelvin))
    assert_one_line_error(code, err, "column `y` has unit `degC`", "(the model's unit)")
    code, _, err = run(capsys, "train", "--data", str(metres), "--data", str(kelvin), "--inputs",
                       "u", "--outputs", "y", "--output-lags", "1", "--out",
                       str(tmp_path / "m2.json"))
    assert_one_line_error(code, err, "column `y` has unit `degC`", "(as in train.csv)")


def test_a_validation_file_that_is_a_training_file_is_refused(sim, capsys):
    # it trained, reporting the shrinkage as chosen by "free run: validation records" --
    # records the fit had seen
    spelt = str(sim["train"].parent / "." / sim["train"].name)
    code, _, err = run(capsys, "train", "--data", str(sim["train"]), "--validation", spelt,
                       "--inputs", "u", "--outputs", "y", "--output-lags", "1", "--out",
                       str(sim["root"] / "never.json"))
    assert_one_line_error(code, err, "--validation", "is also a --data file")
    assert not (sim["root"] / "never.json").exists()


def test_generate_names_the_files_an_earlier_run_left_in_its_folder(tmp_path, capsys,
                                                                     monkeypatch):
    import ebs_surrogate.plant as plant

    small = {k: _first_order(20, i) for i, k in enumerate(["train", "val1", "val2", "val3",
                                                            "val4"])}
    monkeypatch.setattr(plant, "generate_ident", lambda seed: dict(small))
    (tmp_path / "steps.csv").write_text("of the default experiment\n")
    code, out, err = run(capsys, "generate", "--experiment", "ident", "--out", str(tmp_path))
    assert code == 0, err
    # steps.csv (another seed, another experiment) sat beside the new train.csv unannounced
    assert "also holds steps.csv of an earlier run" in err
    assert (tmp_path / "steps.csv").read_text() == "of the default experiment\n"
