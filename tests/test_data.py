"""Tests of ebs_surrogate.data: CSV/MDF readers and writers, validation, resampling, splits."""

from __future__ import annotations

import gc
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ebs_surrogate.cli.common import error_message
from ebs_surrogate.data import (
    Dataset,
    read_csv,
    read_dataset,
    read_mdf,
    require_signals,
    resample,
    split,
    uniform_grid,
    write_csv,
    write_manifest,
    write_mdf,
)
from ebs_surrogate.errors import DataError

WriteText = Callable[[str, str], Path]

GOOD = "time,pedal_travel,mc_pressure\n0.000,1.0,2.0\n0.001,1.5,2.5\n0.002,2.0,3.0\n"


def esc(path: Path) -> str:
    return re.escape(str(path))


# --------------------------------------------------------------------------- CSV validation


def test_read_csv_good(write_text: WriteText) -> None:
    ds = read_csv(write_text("good.csv", GOOD))
    assert ds.columns == ("pedal_travel", "mc_pressure")
    assert ds.name == "good.csv"
    np.testing.assert_array_equal(ds["pedal_travel"], [1.0, 1.5, 2.0])
    assert ds.units == {"pedal_travel": "mm", "mc_pressure": "bar"}  # from the signal table
    assert ds.sample_time == pytest.approx(1e-3)


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.csv"
    with pytest.raises(DataError, match=f"{esc(path)}: no such file"):
        read_csv(path)


def test_empty_file(write_text: WriteText) -> None:
    path = write_text("empty.csv", "")
    with pytest.raises(DataError, match=f"{esc(path)}: empty file"):
        read_csv(path)


def test_header_only(write_text: WriteText) -> None:
    path = write_text("hdr.csv", "time,pedal_travel\n")
    with pytest.raises(DataError, match=f"{esc(path)}: header only, no data rows"):
        read_csv(path)


def test_missing_time_column(write_text: WriteText) -> None:
    path = write_text("notime.csv", "t,pedal_travel\n0,1\n1,2\n")
    with pytest.raises(DataError, match=f"{esc(path)}: row 1: missing `time` column; found: t"):
        read_csv(path)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("time;pedal_travel\n0;1\n0,001;2\n", "the columns are separated by semicolons"),
        ("time\tpedal_travel\n0\t1\n0.001\t2\n", "the columns are separated by tabs"),
        ('"time","pedal_travel"\n0,1\n0.001,2\n', "quoted names; write the file without"),
    ],
)
def test_other_csv_dialects_are_named(write_text: WriteText, text: str, needle: str) -> None:
    path = write_text("dialect.csv", text)
    with pytest.raises(DataError, match=f"{esc(path)}: row 1: {needle}"):
        read_csv(path)


def test_time_not_first(write_text: WriteText) -> None:
    path = write_text("order.csv", "pedal_travel,time\n1,0\n2,1\n")
    with pytest.raises(DataError, match=f"{esc(path)}: row 1: first column must be `time`"):
        read_csv(path)


def test_duplicate_column(write_text: WriteText) -> None:
    path = write_text("dup.csv", "time,a,b,a\n0,1,2,3\n1,1,2,3\n")
    with pytest.raises(DataError, match=f"{esc(path)}: row 1: duplicate column `a`"):
        read_csv(path)


def test_empty_column_name(write_text: WriteText) -> None:
    path = write_text("emptyname.csv", "time,a,\n0,1,2\n1,1,2\n")
    with pytest.raises(DataError, match=f"{esc(path)}: row 1: column 3 has an empty name"):
        read_csv(path)


def test_missing_required_column(write_text: WriteText) -> None:
    ds = read_csv(write_text("req.csv", GOOD))
    msg = "inputs: unknown signal `motor_current`; req.csv has: pedal_travel, mc_pressure"
    with pytest.raises(DataError, match=re.escape(msg)) as info:
        require_signals(ds, ["pedal_travel", "motor_current"], argument="inputs")
    # the library names the argument; the command line names its flag
    assert info.value.argument == "inputs"
    assert error_message(info.value) == "--" + msg
    require_signals(ds, ["mc_pressure"], argument="inputs")  # no error


def test_read_dataset_channels_missing(write_text: WriteText) -> None:
    path = write_text("chan.csv", GOOD)
    with pytest.raises(DataError, match=r"channels: unknown signal `x`; chan\.csv has"):
        read_dataset(path, channels=["x"])
    assert read_dataset(path, channels=["mc_pressure"]).columns == ("mc_pressure",)


def test_non_numeric_cell(write_text: WriteText) -> None:
    path = write_text("text.csv", GOOD + "0.003,abc,3.5\n")
    with pytest.raises(
        DataError, match=f"{esc(path)}: column `pedal_travel` row 5: not a number \\('abc'\\)"
    ):
        read_csv(path)


def test_empty_cell(write_text: WriteText) -> None:
    path = write_text("blank.csv", "time,a,b\n0,1,2\n0.001,,2\n")
    with pytest.raises(DataError, match=f"{esc(path)}: column `a` row 3: not a number \\(''\\)"):
        read_csv(path)


@pytest.mark.parametrize("cell", ["nan", "inf", "-Infinity"])
def test_non_finite_cell(write_text: WriteText, cell: str) -> None:
    path = write_text("nan.csv", f"time,a,b\n0,1,2\n0.001,1,2\n0.002,1,{cell}\n")
    with pytest.raises(
        DataError, match=f"{esc(path)}: column `b` row 4: not a finite number \\('{cell}'\\)"
    ):
        read_csv(path)


def test_time_decreasing(write_text: WriteText) -> None:
    path = write_text("back.csv", "time,a\n0,1\n0.002,1\n0.001,1\n")
    with pytest.raises(
        DataError, match=f"{esc(path)}: column `time` row 4: time not strictly increasing"
    ):
        read_csv(path)


def test_duplicate_time(write_text: WriteText) -> None:
    path = write_text("duptime.csv", "time,a\n0,1\n0.001,1\n0.001,2\n0.002,1\n")
    with pytest.raises(
        DataError, match=f"{esc(path)}: column `time` row 4: duplicate time stamp 0.001"
    ):
        read_csv(path)


def test_non_uniform_sampling(write_text: WriteText) -> None:
    path = write_text("jitter.csv", "time,a\n0,1\n0.001,1\n0.002,1\n0.0035,1\n0.0045,1\n")
    with pytest.raises(
        DataError, match=f"{esc(path)}: column `time` row 5: non-uniform sampling.*`resample`"
    ) as info:
        read_csv(path)
    assert "--" not in str(info.value) and info.value.argument == "resample"
    assert error_message(info.value).endswith("uniform grid with --resample (a rate in Hz)")
    ds = read_csv(path, resample=1000)  # accepted when resampling is asked for
    np.testing.assert_allclose(ds.time, [0, 0.001, 0.002, 0.003, 0.004], atol=1e-15)


def test_small_jitter_accepted(write_text: WriteText) -> None:
    path = write_text("ok.csv", "time,a\n0,1\n0.001,1\n0.002005,1\n0.003,1\n")
    assert read_csv(path).n_samples == 4


@pytest.mark.parametrize(
    ("body", "row", "what"),
    [("0,1,2\n0.001,1\n", 3, "2 fields"), ("0,1,2\n0.001,1,2,3\n", 3, "4 fields")],
)
def test_ragged_rows(write_text: WriteText, body: str, row: int, what: str) -> None:
    path = write_text("ragged.csv", "time,a,b\n" + body)
    with pytest.raises(DataError, match=f"{esc(path)}: row {row}: {what}, expected 3 fields"):
        read_csv(path)


def test_all_rows_short(write_text: WriteText) -> None:
    path = write_text("short.csv", "time,a,b\n0,1\n0.001,1\n")
    with pytest.raises(DataError, match=f"{esc(path)}: row 2: 2 fields, expected 3"):
        read_csv(path)


def test_blank_line_inside(write_text: WriteText) -> None:
    path = write_text("gap.csv", "time,a\n0,1\n\n0.001,1\n")
    with pytest.raises(DataError, match=f"{esc(path)}: row 3: empty line"):
        read_csv(path)


def test_single_row(write_text: WriteText) -> None:
    path = write_text("one.csv", "time,a\n0,1\n")
    with pytest.raises(DataError, match=f"{esc(path)}: only 1 data row"):
        read_csv(path)


def test_crlf_and_bom_accepted(tmp_path: Path) -> None:
    path = tmp_path / "win.csv"
    path.write_bytes("\ufefftime,a\r\n0,1\r\n0.001,2\r\n".encode())
    np.testing.assert_array_equal(read_csv(path)["a"], [1.0, 2.0])


def test_bad_resample_rate(write_text: WriteText) -> None:
    with pytest.raises(DataError, match="`resample` must be a positive number of Hz"):
        read_csv(write_text("r.csv", GOOD), resample=-5)


def test_unsupported_suffix(write_text: WriteText) -> None:
    path = write_text("data.txt", GOOD)
    with pytest.raises(DataError, match=f"{esc(path)}: unsupported file type `.txt`"):
        read_dataset(path)


# --------------------------------------------------------------------------- manifest


def test_manifest_units_picked_up(write_text: WriteText) -> None:
    write_text(
        "manifest.json",
        json.dumps(
            {"sample_time": 0.001, "signals": {"pedal_travel": {"unit": "cm"}, "x": {"unit": "V"}}}
        ),
    )
    path = write_text("m.csv", "time,pedal_travel,mc_pressure,x,y\n0,1,2,3,4\n0.001,1,2,3,4\n")
    ds = read_csv(path)
    # a known signal comes in the package's unit, converted exactly; others as declared
    assert ds.units == {"pedal_travel": "mm", "mc_pressure": "bar", "x": "V", "y": ""}
    np.testing.assert_array_equal(ds["pedal_travel"], [10.0, 10.0])
    np.testing.assert_array_equal(ds["x"], [3.0, 3.0])


def test_a_manifest_that_is_a_folder_is_refused(write_text: WriteText) -> None:
    """It was silently ignored, and the units it should have given were the defaults."""
    path = write_text("m.csv", "time,pedal_travel\n0,1\n0.001,1\n")
    (path.parent / "manifest.json").mkdir()
    with pytest.raises(DataError, match=r"manifest.json: is a folder, expected a manifest file"):
        read_csv(path)


def test_manifest_units_converted_exactly_or_refused(write_text: WriteText) -> None:
    path = write_text("m.csv", "time,actuator_pressure,actuator_volume\n0,1234.5,2e-6\n"
                               "0.001,0.1,3e-6\n")
    units = {"actuator_pressure": {"unit": "kPa"}, "actuator_volume": {"unit": "m3"}}
    write_text("manifest.json", json.dumps({"signals": units}))
    ds = read_csv(path)
    assert ds.units == {"actuator_pressure": "bar", "actuator_volume": "cm3"}
    np.testing.assert_array_equal(ds["actuator_pressure"], [1234.5 / 100.0, 0.1 / 100.0])
    np.testing.assert_array_equal(ds["actuator_volume"], [2e-6 * 1e6, 3e-6 * 1e6])
    write_text("manifest.json", json.dumps({"signals": {"actuator_pressure": {"unit": "mm"}}}))
    with pytest.raises(DataError, match=r"m\.csv: column `actuator_pressure` has unit `mm`, "
                                        r"which cannot be converted exactly to `bar`"):
        read_csv(path)


def test_explicit_manifest_missing(write_text: WriteText, tmp_path: Path) -> None:
    path = write_text("m.csv", GOOD)
    mpath = tmp_path / "other.json"
    with pytest.raises(DataError, match=f"{esc(mpath)}: no such manifest file"):
        read_csv(path, manifest=mpath)


def test_manifest_invalid_json(write_text: WriteText) -> None:
    mpath = write_text("manifest.json", "{not json")
    with pytest.raises(DataError, match=f"{esc(mpath)}: invalid JSON at line 1"):
        read_csv(write_text("m.csv", GOOD))


def test_manifest_sample_time_mismatch(write_text: WriteText) -> None:
    mpath = write_text("manifest.json", '{"sample_time": 0.01}')
    path = write_text("m.csv", GOOD)
    with pytest.raises(DataError, match=f"{esc(path)}: column `time`: sample time .* {esc(mpath)}"):
        read_csv(path)


def test_write_manifest(tmp_path: Path, ramp_dataset: Dataset) -> None:
    other = Dataset(ramp_dataset.time[:50], {"x": ramp_dataset.time[:50]}, {"x": "V"}, "b")
    target = write_manifest(
        tmp_path / "out", {"a.csv": ramp_dataset, "b.csv": other}, extra={"seed": 3}
    )
    text = target.read_text()
    doc = json.loads(text)
    assert doc["sample_time"] == 0.001
    assert doc["seed"] == 3
    assert doc["signals"]["pedal_travel"] == {
        "unit": "mm",
        "description": "driver pedal travel (sensor)",
    }
    assert doc["signals"]["x"] == {"unit": "V"}
    assert doc["files"]["a.csv"] == {
        "columns": ["time", "pedal_travel", "mc_pressure"],
        "duration": 0.199,
        "n_samples": 200,
    }
    assert text == json.dumps(doc, sort_keys=True, indent=2) + "\n"
    write_manifest(tmp_path / "out", {"a.csv": ramp_dataset, "b.csv": other}, extra={"seed": 3})
    assert target.read_text() == text  # deterministic
    # written units are read back
    write_csv(ramp_dataset.select(["pedal_travel"]), tmp_path / "out" / "a.csv")
    assert read_csv(tmp_path / "out" / "a.csv").units == {"pedal_travel": "mm"}


def test_write_manifest_single_dataset_and_reserved_extra(
    tmp_path: Path, ramp_dataset: Dataset
) -> None:
    doc = json.loads(write_manifest(tmp_path, ramp_dataset).read_text())
    assert list(doc["files"]) == ["ramp.csv"]
    with pytest.raises(DataError, match="extra: key `files` is reserved"):
        write_manifest(tmp_path, ramp_dataset, extra={"files": 1})


def test_write_manifest_mixed_sample_times(tmp_path: Path, ramp_dataset: Dataset) -> None:
    slow = ramp_dataset.resample(100.0)
    with pytest.raises(DataError, match="slow.csv has sample time 0.01 s but a.csv has 0.001 s"):
        write_manifest(tmp_path, {"a.csv": ramp_dataset, "slow.csv": slow})


# --------------------------------------------------------------------------- writers


@pytest.mark.parametrize("writer", [write_csv, write_mdf, write_manifest])
def test_output_dir_not_writable(tmp_path: Path, ramp_dataset: Dataset, writer: object) -> None:
    (tmp_path / "afile").write_text("x")
    target = tmp_path / "afile" / "sub"
    argument = "directory" if writer is write_manifest else "path"
    with pytest.raises(DataError, match=f"^{argument} {esc(target)}: ") as info:
        if writer is write_manifest:
            write_manifest(target, ramp_dataset)
        else:
            writer(ramp_dataset, target / "out.csv")  # type: ignore[operator]
    assert info.value.argument == argument


def test_write_csv_refuses_nan(tmp_path: Path, ramp_dataset: Dataset) -> None:
    values = ramp_dataset["mc_pressure"].copy()
    values[7] = np.nan
    bad = Dataset(ramp_dataset.time, {"mc_pressure": values}, name="bad")
    path = tmp_path / "bad.csv"
    with pytest.raises(DataError,
                       match=f"{esc(path)}: column `mc_pressure` sample 7: not a finite number"):
        write_csv(bad, path)
    assert not path.exists()


def test_csv_round_trip(tmp_path: Path, ramp_dataset: Dataset) -> None:
    first = write_csv(ramp_dataset, tmp_path / "a.csv")
    text = first.read_text()
    assert text.splitlines()[:2] == ["time,pedal_travel,mc_pressure", "0.000000,1,0"]
    back = read_csv(first)
    np.testing.assert_allclose(back.time, ramp_dataset.time, rtol=0, atol=5e-7)
    for name in ramp_dataset.columns:
        np.testing.assert_allclose(back[name], ramp_dataset[name], rtol=5e-9, atol=1e-300)
    second = write_csv(back, tmp_path / "b.csv")
    assert second.read_bytes() == first.read_bytes()


def test_mdf_round_trip(tmp_path: Path, ramp_dataset: Dataset) -> None:
    pytest.importorskip("asammdf")
    path = write_mdf(ramp_dataset, tmp_path / "log.mf4")
    back = read_mdf(path, ["mc_pressure", "pedal_travel"], rate=1000)
    assert back.columns == ("mc_pressure", "pedal_travel")
    assert back.units == {"mc_pressure": "bar", "pedal_travel": "mm"}
    assert back.name == "log.mf4"
    np.testing.assert_allclose(back.time, ramp_dataset.time, rtol=0, atol=1e-12)
    for name in ramp_dataset.columns:
        np.testing.assert_allclose(back[name], ramp_dataset[name], rtol=1e-12, atol=1e-12)
    via_dispatch = read_dataset(path, rate=1000)  # default: every known signal in the file
    assert set(via_dispatch.columns) == {"pedal_travel", "mc_pressure"}


def test_mdf_resampled_and_float32(tmp_path: Path) -> None:
    asammdf = pytest.importorskip("asammdf")
    path = tmp_path / "mixed.mf4"
    t_fast = np.arange(1001) / 1000.0
    t_slow = 0.0005 + np.arange(200) / 200.0
    mdf = asammdf.MDF(version="4.10")
    mdf.append([asammdf.Signal((3 * t_fast).astype(np.float32), t_fast, name="a", unit="V")])
    mdf.append([asammdf.Signal(2 * t_slow + 1, t_slow, name="motor_current")])
    mdf.save(path)
    mdf.close()
    ds = read_mdf(path, ["a", "motor_current"], rate=100)
    assert ds.time[0] == pytest.approx(0.0005)  # first common time
    assert ds.time[-1] <= t_slow[-1]
    np.testing.assert_allclose(np.diff(ds.time), 0.01, rtol=1e-9)
    np.testing.assert_allclose(ds["a"], 3 * ds.time, rtol=1e-6)  # float32 channel
    np.testing.assert_allclose(ds["motor_current"], 2 * ds.time + 1, rtol=1e-12)
    assert ds.units == {"a": "V", "motor_current": "A"}  # fallback to the signal table


def test_mdf_channel_in_several_groups_is_read_where_it_is_densest(tmp_path: Path) -> None:
    asammdf = pytest.importorskip("asammdf")
    path = tmp_path / "twice.mf4"
    t_slow, t_fast = np.arange(11) / 10.0, np.arange(1001) / 1000.0
    mdf = asammdf.MDF(version="4.10")
    # The same name logged twice: first at 10 Hz (a bus copy), then at 1 kHz with other values.
    mdf.append([asammdf.Signal(np.zeros(11), t_slow, name="mc_pressure", unit="bar")])
    mdf.append([asammdf.Signal(5 * t_fast, t_fast, name="mc_pressure", unit="bar")])
    mdf.save(path)
    mdf.close()
    ds = read_mdf(path, ["mc_pressure"], rate=1000)
    np.testing.assert_allclose(ds["mc_pressure"], 5 * ds.time, rtol=1e-12)


def test_mdf_missing_channel(tmp_path: Path, ramp_dataset: Dataset) -> None:
    pytest.importorskip("asammdf")
    path = write_mdf(ramp_dataset, tmp_path / "log.mf4")
    with pytest.raises(
        DataError,
        match=f"{esc(path)}: channel `motor_current` not found; available \\(2\\): mc_pressure, "
        "pedal_travel",
    ):
        read_mdf(path, ["pedal_travel", "motor_current"], rate=1000)


def test_mdf_corrupt(tmp_path: Path) -> None:
    pytest.importorskip("asammdf")
    path = tmp_path / "bad.mf4"
    path.write_bytes(b"garbage!" * 64)
    seen: list[object] = []
    hook = sys.unraisablehook
    sys.unraisablehook = seen.append
    try:
        with pytest.raises(DataError, match=f"{esc(path)}: not a readable MDF file"):
            read_mdf(path, ["a"], rate=1000)
        gc.collect()
    finally:
        sys.unraisablehook = hook
    assert seen == []  # asammdf's half-built object used to print a traceback on exit


def test_mdf_units_come_in_the_package_units(tmp_path: Path) -> None:
    asammdf = pytest.importorskip("asammdf")
    path = tmp_path / "kpa.mf4"
    t = np.arange(50) / 1000.0
    mdf = asammdf.MDF(version="4.10")
    mdf.append([asammdf.Signal(1000.0 + t, t, name="actuator_pressure", unit="kPa")])
    mdf.save(path)
    mdf.close()
    ds = read_mdf(path, ["actuator_pressure"], rate=1000)
    assert ds.units == {"actuator_pressure": "bar"}
    np.testing.assert_allclose(ds["actuator_pressure"], (1000.0 + ds.time) / 100.0, rtol=1e-12)


# asammdf's __del__ fails on a half-opened file; that is its noise, not ours
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_mdf_truncated(tmp_path: Path, ramp_dataset: Dataset) -> None:
    pytest.importorskip("asammdf")
    path = write_mdf(ramp_dataset, tmp_path / "cut.mf4")
    path.write_bytes(path.read_bytes()[:300])
    with pytest.raises(DataError, match=f"{esc(path)}: not a readable MDF file"):
        read_mdf(path, ["pedal_travel"], rate=1000)
    gc.collect()  # run that __del__ here, under the filter above


def test_mdf_missing_and_empty(tmp_path: Path) -> None:
    pytest.importorskip("asammdf")
    path = tmp_path / "none.mf4"
    with pytest.raises(DataError, match=f"{esc(path)}: no such file"):
        read_mdf(path, ["a"], rate=1000)
    path.write_bytes(b"")
    with pytest.raises(DataError, match=f"{esc(path)}: empty file"):
        read_mdf(path, ["a"], rate=1000)


def test_mdf_needs_rate(tmp_path: Path) -> None:
    path = tmp_path / "x.mf4"
    with pytest.raises(DataError, match=f"{esc(path)}: MDF data needs a sample rate"):
        read_dataset(path)


def test_mdf_without_asammdf(
    tmp_path: Path, ramp_dataset: Dataset, monkeypatch: pytest.MonkeyPatch
) -> None:
    import sys

    monkeypatch.setitem(sys.modules, "asammdf", None)  # makes `import asammdf` fail
    with pytest.raises(DataError, match=re.escape("pip install 'ebs-surrogate[mdf]'")):
        write_mdf(ramp_dataset, tmp_path / "x.mf4")


# --------------------------------------------------------------------------- resample / split


def test_resample_linear_signal() -> None:
    time = np.sort(np.concatenate([[0.0, 1.0], np.random.default_rng(0).uniform(0, 1, 50)]))
    ds = Dataset(time, {"y": 3.0 * time - 2.0}, {"y": "bar"}, "lin")
    out = resample(ds, 250)
    np.testing.assert_allclose(out.time, np.arange(251) / 250, atol=1e-15)
    np.testing.assert_allclose(out["y"], 3.0 * out.time - 2.0, atol=1e-12)
    assert out.units == {"y": "bar"} and out.name == "lin"
    assert ds.resample(250).n_samples == 251


def test_resample_bad_rate(ramp_dataset: Dataset) -> None:
    with pytest.raises(DataError, match="`rate` must be a positive number of Hz, got 0"):
        resample(ramp_dataset, 0)
    with pytest.raises(DataError, match="ramp.csv: 0.199 s at 1 Hz gives fewer than 2 samples"):
        resample(ramp_dataset, 1)


def test_uniform_grid_includes_end() -> None:
    grid = uniform_grid(0.0, 59.999, 1000.0)
    assert grid.shape == (60000,) and grid[-1] == pytest.approx(59.999)


def test_split(ramp_dataset: Dataset) -> None:
    first, second = split(ramp_dataset, 0.7)
    assert (first.n_samples, second.n_samples) == (140, 60)
    np.testing.assert_array_equal(np.concatenate([first.time, second.time]), ramp_dataset.time)
    assert second.time[0] == ramp_dataset.time[140]
    assert first.units == ramp_dataset.units
    with pytest.raises(DataError, match="`fraction` must be between 0 and 1"):
        split(ramp_dataset, 1.0)
    with pytest.raises(DataError, match="each part needs at least 2"):
        split(ramp_dataset, 0.001)


# --------------------------------------------------------------------------- properties

# every value the readers take (up to MAX_MAGNITUDE)
finite = st.floats(min_value=-1e100, max_value=1e100, allow_nan=False, allow_infinity=False)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    data=st.data(),
    n=st.integers(min_value=2, max_value=40),
    n_sig=st.integers(min_value=1, max_value=4),
    start_ms=st.integers(min_value=-10_000, max_value=10_000),
    step=st.sampled_from([1e-3, 2e-3, 0.01, 0.5]),
)
def test_csv_round_trip_random(
    tmp_path: Path, data: st.DataObject, n: int, n_sig: int, start_ms: int, step: float
) -> None:
    time = start_ms / 1000 + np.arange(n) * step
    signals = {
        f"s{k}": np.array(data.draw(st.lists(finite, min_size=n, max_size=n))) for k in range(n_sig)
    }
    ds = Dataset(time, signals, name="rand")
    first = write_csv(ds, tmp_path / "a.csv")
    back = read_csv(first)
    np.testing.assert_allclose(back.time, time, rtol=0, atol=6e-7)
    for name, values in signals.items():
        np.testing.assert_allclose(back[name], values, rtol=5e-9, atol=0)
    assert write_csv(back, tmp_path / "b.csv").read_bytes() == first.read_bytes()
