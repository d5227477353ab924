"""Data files as real logs look: found by an audit of the data path (``generate``, ``train``,
``predict``, ``evaluate`` and the ``csv`` scenarios) with measurement exports."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from ebs_surrogate.data import read_csv, rounded_step
from ebs_surrogate.errors import DataError


def _jittered(n: int, hz: float, jitter: float, seed: int) -> np.ndarray:
    """Stamps ``k / hz`` of a logger whose clock jitters by ``jitter`` samples (uniform)."""
    k = np.arange(n)
    return (k + np.random.default_rng(seed).uniform(-jitter, jitter, n)) / hz


@pytest.mark.parametrize("fmt", ["%.9f", "%r"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_jittered_stamps_of_a_1khz_logger_give_its_sample_time(tmp_path: Path, fmt: str,
                                                               seed: int) -> None:
    """A 1 kHz log whose stamps (9 decimals, or full precision) jitter by 0.2 % of a sample,
    within the 1 % the reader accepts, is 1 kHz.  The median step is one noisy step: it gave
    0.000999991 s on one record and 0.001 on the next, so two records of one logger were
    refused together and a model trained on one refused the other."""
    rows = [f"{fmt % float(t)},{np.sin(t):.9g}"
            for t in _jittered(20_001, 1000.0, 0.002, seed)]
    path = tmp_path / "log.csv"
    path.write_text("time,pedal_travel\n" + "\n".join(rows) + "\n")
    assert read_csv(path).sample_time == 0.001


@pytest.mark.parametrize("hz", [30.0, 750.0])
def test_jittered_stamps_of_a_whole_number_of_hertz(hz: float) -> None:
    assert rounded_step(_jittered(20_001, hz, 0.002, 0)) == 1.0 / hz


@pytest.mark.parametrize("hz", [1000.3, 999.5])
def test_jittered_stamps_of_an_off_nominal_clock_keep_its_rate(hz: float) -> None:
    """The least-squares step is snapped only within its uncertainty: a clock at 1000.3 Hz
    stays at 1000.3 Hz (to 1e-6), it is not taken for 1 kHz."""
    step = rounded_step(_jittered(20_001, hz, 0.002, 0))
    assert step == pytest.approx(1.0 / hz, rel=1e-8)
    assert step != 0.001


@pytest.mark.parametrize(("content", "byte"), [
    (b"\x00" * 100_000, 0),  # a logger's preallocated file that was never written
    ("time,a\n0,1\n0.001,2\n".encode("utf-16-le"), 1),  # UTF-16 without a BOM
    (b"\xef\xbb\xbftime,a\n0,1\n\x00\x00\n", 14),
])
def test_a_file_with_nul_bytes_is_not_text(tmp_path: Path, content: bytes, byte: int) -> None:
    """NUL bytes are valid UTF-8: a zero-filled file was read as one header row of 100 000 NULs
    and echoed whole to stderr (``missing `time` column; found: \\x00\\x00...``)."""
    path = tmp_path / "log.csv"
    path.write_bytes(content)
    with pytest.raises(DataError, match=f"log.csv: not a text file \\(a NUL byte at byte "
                                        f"{byte};") as info:
        read_csv(path)
    assert len(str(info.value)) < 300


def test_a_runaway_cell_or_header_is_not_echoed_whole(tmp_path: Path) -> None:
    cell = tmp_path / "cell.csv"
    cell.write_text("time,a\n0,1\n0.001," + "x" * 1_000_000 + "\n")
    with pytest.raises(DataError, match=r"column `a` row 3: not a number \('x{40}\.\.\.'\)$"):
        read_csv(cell)
    header = tmp_path / "header.csv"
    header.write_text("Zeit," + ",".join(f"c{i}" for i in range(100_000)) + "\n")
    with pytest.raises(DataError, match=r"found: Zeit, c0, c1, c2, c3, c4, c5, c6, \.\.\. "
                                        r"\(99993 more\); for files") as info:
        read_csv(header)
    assert len(str(info.value)) < 300


def _ms_log(folder: Path, unit: str | None) -> Path:
    folder.mkdir()
    rows = [f"{k:.3f},{np.sin(k / 50.0):.9g}" for k in range(2000)]  # time in ms
    path = folder / "log.csv"
    path.write_text("time,pedal_travel\n" + "\n".join(rows) + "\n")
    if unit is not None:
        (folder / "manifest.json").write_text(
            json.dumps({"signals": {"time": {"unit": unit}, "pedal_travel": {"unit": "mm"}}}))
    return path


@pytest.mark.parametrize(("unit", "scale"), [("ms", 1e3), ("us", 1e6), ("s", 1.0)])
def test_a_time_unit_in_the_manifest_is_converted_to_seconds(tmp_path: Path, unit: str,
                                                             scale: float) -> None:
    """A manifest that gives `time` the unit `ms` was ignored: a 1 kHz log stamped in ms was
    read as 1 Hz, and `train` wrote a model with a sample time of 1 s without a word."""
    ds = read_csv(_ms_log(tmp_path / "a", unit))
    assert ds.sample_time == 1.0 / scale
    np.testing.assert_array_equal(ds.time, np.arange(2000) / scale)


def test_a_time_unit_that_is_not_a_power_of_ten_of_seconds_is_refused(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=r"log.csv: column `time` has unit `min` in .*"
                                        r"manifest.json, which cannot be converted exactly"):
        read_csv(_ms_log(tmp_path / "a", "min"))


@pytest.mark.parametrize("newline", ["\r", "\r\n"])
def test_classic_mac_line_endings_read_as_lines(tmp_path: Path, newline: str) -> None:
    """A CSV with CR alone between rows (Excel's "CSV (Macintosh)", old loggers) was one line:
    refused as ``row 1: duplicate column `0```, a message about nothing in the file."""
    rows = ["time,pedal_travel"] + [f"{k / 1000:.6f},{k % 7}" for k in range(50)]
    lf, other = tmp_path / "lf.csv", tmp_path / "other.csv"
    lf.write_text("\n".join(rows) + "\n")
    other.write_bytes((newline.join(rows) + newline).encode())
    a, b = read_csv(lf), read_csv(other)
    np.testing.assert_array_equal(a.time, b.time)
    np.testing.assert_array_equal(a["pedal_travel"], b["pedal_travel"])
    bad = tmp_path / "bad.csv"
    bad.write_bytes(newline.join(rows[:10] + ["0.009,x"] + rows[11:]).encode())
    with pytest.raises(DataError, match=r"column `pedal_travel` row 11: not a number \('x'\)"):
        read_csv(bad)


@pytest.mark.parametrize("name", ["Time", "TIME", "timestamps", "time [s]", "Time (ms)",
                                  "time_s"])
@pytest.mark.parametrize("sample_time", [None, 0.001])
def test_a_time_column_spelt_otherwise_is_named(tmp_path: Path, name: str,
                                                sample_time: float | None) -> None:
    """``Time`` was 'missing `time` column; ... pass --sample-time', and with --sample-time it
    was read as a signal: its stamps, with any gap in them, were replaced by ``k * Ts``."""
    path = tmp_path / "log.csv"
    path.write_text(f"{name},pedal_travel\n0,1\n0.001,2\n0.005,3\n")
    with pytest.raises(DataError, match=f"log.csv: row 1: column 1 `{re.escape(name)}` looks "
                                        "like the time column; name it `time`"):
        read_csv(path, sample_time=sample_time)


def test_a_signal_whose_name_starts_with_time_is_a_signal(tmp_path: Path) -> None:
    path = tmp_path / "log.csv"
    path.write_text("time,time_to_lock,timer\n0,1,1\n0.001,2,2\n0.002,3,3\n")
    assert read_csv(path).columns == ("time_to_lock", "timer")


def test_a_quoted_name_after_the_first_is_refused(tmp_path: Path) -> None:
    """Only a quoted first name was refused; ``time,"pedal_travel"`` gave a column named with
    its quotes, which no preset or option finds."""
    path = tmp_path / "log.csv"
    path.write_text('time,"pedal_travel"\n0,1\n0.001,2\n')
    with pytest.raises(DataError, match="log.csv: row 1: quoted names"):
        read_csv(path)


def _demand_log(folder: Path, manifest: dict[str, object] | None) -> Path:
    folder.mkdir()
    t = np.arange(0, 310) / 1000.0
    rows = "\n".join(f"{a:.3f},{8.0 if a >= 0.05 else 0.0:g}" for a in t)
    (folder / "rec.csv").write_text("time,pressure_demand\n" + rows + "\n")
    if manifest is not None:
        (folder / "manifest.json").write_text(json.dumps(manifest))
    scenario = folder / "replay.toml"
    scenario.write_text('duration = 0.3\nsample_time = 0.001\n[reference]\nkind = "csv"\n'
                        'file = "rec.csv"\n')
    return scenario


def test_a_recorded_demand_is_read_in_the_units_of_its_manifest(tmp_path: Path) -> None:
    """A demand logged in MPa (its manifest says so; train reads the same file as 80 bar) was
    replayed as 8 bar, without a word."""
    from ebs_surrogate.closedloop.scenarios import load_scenario

    mpa = {"signals": {"pressure_demand": {"unit": "MPa"}}}
    ref = load_scenario(_demand_log(tmp_path / "a", mpa)).reference_signal()
    assert ref[100] == 80.0 and ref[0] == 0.0
    ref = load_scenario(_demand_log(tmp_path / "b", None)).reference_signal()
    assert ref[100] == 8.0
    in_ms = {"signals": {"time": {"unit": "ms"}}}  # stamps 0..0.309 "ms": the step at 50 us
    ref = load_scenario(_demand_log(tmp_path / "c", in_ms)).reference_signal()
    assert ref[0] == 0.0 and ref[1] == 8.0


def test_a_recorded_demand_in_a_unit_that_is_no_pressure_is_refused(tmp_path: Path) -> None:
    from ebs_surrogate.closedloop.scenarios import load_scenario
    from ebs_surrogate.errors import ScenarioError

    psi = {"signals": {"pressure_demand": {"unit": "psi"}}}
    with pytest.raises(ScenarioError, match=r"replay.toml: `reference.file` .*rec.csv: column "
                                            r"`pressure_demand` has unit `psi`, which cannot"):
        load_scenario(_demand_log(tmp_path / "a", psi))


def test_a_record_stamped_in_ms_is_not_sent_to_resampling(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A 1 kHz record whose time column is in ms has a sample time of 1 s; `evaluate` said
    'resample the data to 1000 Hz (--resample)', and that stretched 20 s of data to 20 000 s
    (2e7 interpolated samples) and scored the model on it."""
    from ebs_surrogate.cli import main

    train = tmp_path / "train.csv"
    k = np.arange(3000)
    u = np.sin(k / 40.0)
    y = np.convolve(u, [0.0, 0.5, 0.3], mode="full")[: k.size]
    train.write_text("time,u,y\n" + "".join(f"{a / 1000:.6f},{b:.9g},{c:.9g}\n"
                                            for a, b, c in zip(k, u, y, strict=True)))
    in_ms = tmp_path / "ms.csv"
    in_ms.write_text("time,u,y\n" + "".join(f"{a:.3f},{b:.9g},{c:.9g}\n"
                                            for a, b, c in zip(k, u, y, strict=True)))
    model = tmp_path / "m.json"
    assert main(["train", "--data", str(train), "--inputs", "u", "--outputs", "y",
                 "--input-lags", "1,2", "--mfs", "1", "--out", str(model)]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(model), str(in_ms)]) == 2
    err = capsys.readouterr().err
    assert "sample time 1 s differs from the model's 0.001 s; is its time column in ms?" in err
    assert "--resample" not in err
    assert main(["train", "--data", str(train), "--validation", str(in_ms), "--inputs", "u",
                 "--outputs", "y", "--input-lags", "1,2", "--mfs", "1",
                 "--out", str(tmp_path / "m2.json")]) == 2
    err = capsys.readouterr().err
    assert "ms.csv: sample time 1 s differs from train.csv's 0.001 s; is its time column" in err


def _epoch_log(path: Path, time: np.ndarray) -> Path:
    path.write_text("time,pedal_travel\n" + "".join(
        f"{t:.6f},{np.sin(k / 30.0):.6g}\n" for k, t in enumerate(time.tolist())))
    return path


@pytest.mark.parametrize("hz", [50_000, 100_000])
def test_uniform_epoch_stamps_at_a_high_rate_are_uniform(tmp_path: Path, hz: int) -> None:
    """Stamps from 1.7e9 s (epoch time) read into doubles are off by up to 1.2e-7 s: at 50 kHz
    and above their steps differ by more than 1 %, and perfectly uniform stamps were refused
    as 'non-uniform sampling (step 1.97887e-05 s, median 2.00272e-05 s, ...)'."""
    ds = read_csv(_epoch_log(tmp_path / "a.csv", 1.7e9 + np.arange(5000) / hz))
    assert ds.sample_time == 1.0 / hz
    (tmp_path / "manifest.json").write_text(json.dumps({"sample_time": 1.0 / hz}))
    assert read_csv(tmp_path / "a.csv").sample_time == 1.0 / hz  # the median step agrees


def test_epoch_stamps_with_a_gap_or_jitter_are_still_refused(tmp_path: Path) -> None:
    time = 1.7e9 + np.delete(np.arange(5000), 2500) / 100_000
    with pytest.raises(DataError, match="row 2502: non-uniform sampling"):
        read_csv(_epoch_log(tmp_path / "gap.csv", time))
    time = 1.7e9 + (np.arange(5000) + np.where(np.arange(5000) == 3000, 0.03, 0.0)) / 1000
    with pytest.raises(DataError, match="row 3002: non-uniform sampling"):
        read_csv(_epoch_log(tmp_path / "jitter.csv", time))


@pytest.mark.parametrize("sep", [" ", "   "])
def test_a_space_separated_file_says_so(tmp_path: Path, sep: str) -> None:
    """Columns separated by spaces were read as one column: 'missing `time` column; found:
    time pedal_travel ...', which names the time column it says is missing."""
    path = tmp_path / "log.csv"
    path.write_text(sep.join(["time", "pedal_travel"]) + "\n" + sep.join(["0", "1"]) + "\n")
    with pytest.raises(DataError, match="log.csv: row 1: the columns are separated by spaces"):
        read_csv(path)


def test_a_single_column_with_a_space_in_its_name_is_still_a_column(tmp_path: Path) -> None:
    path = tmp_path / "log.csv"
    path.write_text("pedal travel\n1\n2\n3\n")
    assert read_csv(path, sample_time=0.001).columns == ("pedal travel",)


@pytest.mark.parametrize(("doc", "message"), [
    ({"Signals": {"actuator_pressure": {"unit": "MPa"}}}, "unknown key `Signals`; the "
     "manifest's key is `signals`"),
    ({"units": {"actuator_pressure": "MPa"}}, "unknown key `units`; the manifest's key is "
     "`signals`"),
    ({"sampletime": 0.002}, "unknown key `sampletime`; the manifest's key is `sample_time`"),
    ({"signals": {"actuator_pressure": {"units": "MPa"}}},
     r"unknown key `signals.actuator_pressure.units` \(a signal has `unit` and"),
])
def test_a_misspelt_manifest_key_is_refused(tmp_path: Path, doc: dict[str, object],
                                            message: str) -> None:
    """A manifest that gave the pressure in MPa under `Signals` (or `units`) was read as no
    manifest at all: the pressure was taken in bar, 10x too small, without a word."""
    path = tmp_path / "log.csv"
    path.write_text("time,actuator_pressure\n0,1\n0.001,2\n0.002,3\n")
    (tmp_path / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(DataError, match=f"manifest.json: {message}"):
        read_csv(path)


def test_a_manifest_with_the_writers_extras_still_reads(tmp_path: Path) -> None:
    path = tmp_path / "log.csv"
    path.write_text("time,actuator_pressure\n0,1\n0.001,2\n0.002,3\n")
    (tmp_path / "manifest.json").write_text(json.dumps({
        "generator": "x", "seed": 1, "files": {}, "sample_time": 0.001,
        "signals": {"actuator_pressure": {"unit": "MPa", "description": "p"}}}))
    assert read_csv(path)["actuator_pressure"][2] == 30.0


def test_a_manifest_written_with_a_byte_order_mark_reads(tmp_path: Path) -> None:
    """Windows editors start UTF-8 with a byte order mark; the manifest was refused
    ("Unexpected UTF-8 BOM") while a CSV file with one was read."""
    path = tmp_path / "log.csv"
    path.write_text("time,actuator_pressure\n0,1\n0.001,2\n0.002,3\n")
    (tmp_path / "manifest.json").write_text(json.dumps({
        "sample_time": 0.001, "signals": {"actuator_pressure": {"unit": "MPa"}}}),
        encoding="utf-8-sig")
    assert read_csv(path)["actuator_pressure"][2] == 30.0


def test_a_zero_filled_file_is_refused_without_reading_it_whole(tmp_path: Path) -> None:
    """A 2 GB file of a header and zeros (a logger's preallocated file) took 17 s and 4 GB to
    refuse: it was read whole before the NULs were looked for."""
    import tracemalloc

    path = tmp_path / "log.csv"
    path.write_text("time,pedal_travel\n0,1\n")
    with open(path, "r+b") as fh:
        fh.truncate(512 << 20)  # sparse: no disk used
    tracemalloc.start()
    try:
        with pytest.raises(DataError, match="not a text file \\(a NUL byte at byte 22;"):
            read_csv(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 64 << 20


def _paper_model(tmp_path: Path) -> tuple[Path, Path]:
    from ebs_surrogate.cli import main

    data = tmp_path / "data"
    data.mkdir()
    k = np.arange(400)
    u1, u2 = np.sin(k / 20.0), np.cos(k / 15.0)
    rows = "".join(f"{a / 1000:.6f},{b:.9g},{c:.9g},{b + c:.9g},{b - c:.9g}\n"
                   for a, b, c in zip(k, u1, u2, strict=True))
    csv = data / "rec.csv"
    csv.write_text("time,u1,u2,y1,y2\n" + rows)
    model = tmp_path / "m.json"
    assert main(["train", "--data", str(csv), "--inputs", "u1,u2", "--outputs", "y1,y2",
                 "--mfs", "1", "--out", str(model)]) == 0
    return model, csv


@pytest.mark.parametrize("manifest_exists", [True, False])
def test_an_output_that_is_the_data_files_manifest_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], manifest_exists: bool) -> None:
    """`predict --out DIR/manifest.json` (or `evaluate --json`, `train --out`) replaced the
    manifest that reading DIR/rec.csv had just read: the folder's units and sample time were
    gone, and the next read took the prediction CSV for a manifest."""
    from ebs_surrogate.cli import main

    model, csv = _paper_model(tmp_path)
    manifest = csv.parent / "manifest.json"
    text = json.dumps({"sample_time": 0.001, "signals": {"y1": {"unit": "bar"}}})
    if manifest_exists:
        manifest.write_text(text)
    capsys.readouterr()
    for argv in (["predict", str(model), str(csv), "--out", str(manifest)],
                 ["evaluate", str(model), str(csv), "--json", str(manifest)],
                 ["train", "--data", str(csv), "--inputs", "u1,u2", "--outputs", "y1,y2",
                  "--mfs", "1", "--out", str(manifest)]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "manifest of the input file" in err and err.count("\n") == 1
        assert manifest.exists() == manifest_exists
        if manifest_exists:
            assert manifest.read_text() == text


@pytest.mark.parametrize(("text", "row"), [
    ("# exported by CANape 21\ntime,pedal_travel\n0,1\n0.001,2\n", 1),
    ("time,pedal_travel\n0,1\n# marker: brake applied\n0.001,2\n", 3),
])
def test_a_comment_line_is_named(tmp_path: Path, text: str, row: int) -> None:
    """A comment line before the header gave 'missing `time` column; found: # exported by
    CANape 21', and one among the data '1 fields, expected 2 fields as in the header'."""
    path = tmp_path / "log.csv"
    path.write_text(text)
    with pytest.raises(DataError, match=f"log.csv: row {row}: a comment line \\(it starts "
                                        "with `#`\\)"):
        read_csv(path)


@pytest.mark.parametrize("units", ["s,mm,bar", "[s],[mm],[bar]", "s,,bar"])
def test_a_units_row_under_the_header_is_named(tmp_path: Path, units: str) -> None:
    """A units row (as many exporters write) was 'column `time` row 2: not a number ('s')'."""
    path = tmp_path / "log.csv"
    path.write_text(f"time,pedal_travel,mc_pressure\n{units}\n0,1,2\n0.001,2,3\n")
    with pytest.raises(DataError, match=r"log.csv: row 2: a row of units \(.*\), not numbers; "
                                        "write the file without it and the units into "
                                        "manifest.json"):
        read_csv(path)


def test_a_text_cell_in_row_2_is_still_named_by_its_column(tmp_path: Path) -> None:
    path = tmp_path / "log.csv"
    path.write_text("time,pedal_travel,status\n0,1,OK\n0.001,2,OK\n")
    with pytest.raises(DataError, match=r"column `status` row 2: not a number \('OK'\)"):
        read_csv(path)


@pytest.mark.parametrize(("header", "message"), [
    ("time,a,", r"column 3 has an empty name \(a comma at the end of the row"),
    (",time,a", r"column 1 has an empty name \(an index column, as pandas' to_csv writes"),
    ("time,,a", r"column 2 has an empty name$"),
])
def test_an_empty_name_says_what_it_likely_is(tmp_path: Path, header: str,
                                              message: str) -> None:
    path = tmp_path / "log.csv"
    path.write_text(f"{header}\n0,1,2\n1,2,3\n")
    with pytest.raises(DataError, match=f"log.csv: row 1: {message}"):
        read_csv(path)


@pytest.mark.parametrize(("content", "where"), [
    ("time,Druck_\u00e4\n0,1\n0.001,2\n".encode("latin-1"), "byte 0xe4 at byte 11, row 1"),
    (b"\xef\xbb\xbftime,a\n0,1\n0.001,2 \xb0C\n", "byte 0xb0 at byte 22, row 3"),
])
def test_a_latin1_file_names_the_byte_and_its_row(tmp_path: Path, content: bytes,
                                                  where: str) -> None:
    """A Windows-1252 export was 'not a UTF-8 text file (byte 6)': the offset left out the BOM
    and the message neither the byte nor its row."""
    path = tmp_path / "log.csv"
    path.write_bytes(content)
    with pytest.raises(DataError, match=f"log.csv: not a UTF-8 text file \\({where}; Latin-1, "
                                        "Windows-1252 or UTF-16\\? save it as UTF-8\\)"):
        read_csv(path)


def test_a_time_column_in_ms_against_sample_time_is_asked_about(tmp_path: Path) -> None:
    path = _ms_log(tmp_path / "a", None)
    with pytest.raises(DataError, match=r"sample time 1 s differs from `sample_time` "
                                        r"\(0.001 s\); is its time column in ms\?"):
        read_csv(path, sample_time=0.001)


def test_a_gap_that_resampling_bridges_is_said(tmp_path: Path, capsys) -> None:
    """``--resample`` interpolates linearly, so 100 dropped rows became a straight line that
    the fit scored as data, without a word (97.8 % on val1 with 0.1 s missing)."""
    from ebs_surrogate.cli import main

    model, csv = _paper_model(tmp_path)
    lines = csv.read_text().splitlines(keepends=True)
    gap = tmp_path / "gap.csv"
    gap.write_text("".join(lines[:201] + lines[251:]))  # t = 0.199 s, then 0.250 s
    for path, said in ((csv, False), (gap, True)):
        assert main(["evaluate", str(model), str(path), "--resample", "1000"]) == 0
        out = capsys.readouterr().out
        assert (f"WARNING: {path.name}: resampling to 1000 Hz bridged 1 gap(s) in the time "
                "stamps by a straight line (the longest 0.051 s from t = 0.199 s, 51 times the "
                "median step)" in out) == said


def test_samples_an_mdf_file_leaves_out_are_said_per_channel(tmp_path: Path) -> None:
    """asammdf leaves out samples marked invalid: a 2 s dropout became a straight line, and
    its pressure fit fell from 97.9 to 73.7 % with nothing said. A channel at a lower rate than
    the grid, up-sampled, has no gap."""
    asammdf = pytest.importorskip("asammdf")
    from ebs_surrogate.data import read_mdf

    t = np.arange(4001) / 1000.0
    keep = (t < 1.0) | (t > 3.0)
    t_slow = np.arange(41) / 10.0
    path = tmp_path / "dropout.mf4"
    mdf = asammdf.MDF(version="4.10")
    mdf.append([asammdf.Signal(np.sin(t[keep]), t[keep], name="a", unit="V"),
                asammdf.Signal(np.cos(t[keep]), t[keep], name="b", unit="V")])
    mdf.append([asammdf.Signal(np.sin(t_slow), t_slow, name="c", unit="V")])
    mdf.save(path)
    mdf.close()
    ds = read_mdf(path, ["a", "b", "c"], rate=1000)
    assert len(ds.notes) == 1
    assert ds.notes[0].startswith(f"{path}: channels `a`, `b`: resampling to 1000 Hz bridged "
                                  "1 gap(s)")
    assert "the longest 2.002 s from t = 0.999 s, 2002 times the median step" in ds.notes[0]
    assert read_mdf(path, ["c"], rate=1000).notes == ()


def test_a_column_no_command_uses_refuses_nothing(tmp_path: Path, capsys) -> None:
    """A measurement export carries channels a model does not use: one of text (a status) or
    with empty cells refused the whole file (``column `status` row 2: not a number ('OK')``).
    The columns the command uses are still checked cell by cell, and every row's fields."""
    from ebs_surrogate.cli import main

    model, csv = _paper_model(tmp_path)
    lines = csv.read_text().splitlines()
    extra = tmp_path / "export.csv"
    extra.write_text("\n".join([lines[0] + ",status,spare"]
                               + [f"{line},OK," for line in lines[1:]]) + "\n")
    assert main(["evaluate", str(model), str(extra)]) == 0
    assert capsys.readouterr().out.count(" y1 ") >= 1
    bad_used = tmp_path / "bad_used.csv"
    bad_used.write_text(extra.read_text().replace(lines[5] + ",OK,",
                                                   lines[5].rsplit(",", 1)[0] + ",OK,OK,"))
    assert main(["evaluate", str(model), str(bad_used)]) == 2
    assert "column `y2` row 6: not a number ('OK')" in capsys.readouterr().err
    ragged = tmp_path / "ragged.csv"
    ragged.write_text(extra.read_text().replace(lines[5] + ",OK,", lines[5] + ",OK,,"))
    assert main(["evaluate", str(model), str(ragged)]) == 2
    assert "row 6: 8 fields, expected 7 fields as in the header" in capsys.readouterr().err


def _own_log(folder: Path, unit: str, seed: int) -> Path:
    folder.mkdir()
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(0.0, 1.0, 40), 10)
    p = np.convolve(u, np.full(5, 0.2))[: u.size]
    rows = "\n".join(f"{k / 1000:.3f},{a:.6f},{b:.6f}"
                     for k, (a, b) in enumerate(zip(u, p, strict=True)))
    (folder / "rec.csv").write_text("time,u,p\n" + rows + "\n")
    (folder / "manifest.json").write_text(json.dumps({"signals": {"p": {"unit": unit}}}))
    return folder / "rec.csv"


def test_a_unit_differing_only_in_case_is_another_unit(tmp_path: Path, capsys) -> None:
    """`mPa` (millipascal) in one record and `MPa` in the other were taken as one unit, because
    units were compared without their case: a factor of 1e9 passed without a word."""
    from ebs_surrogate.cli.main import main

    mega, milli = _own_log(tmp_path / "a", "MPa", 0), _own_log(tmp_path / "b", "mPa", 1)
    out = tmp_path / "m.json"
    args = ["train", "--inputs", "u", "--outputs", "p", "--data", str(mega), "--out", str(out)]
    assert main([*args, "--data", str(milli)]) == 2
    err = capsys.readouterr().err
    assert "column `p` has unit `mPa`, which cannot be converted exactly to `MPa`" in err
    assert not out.exists()
    assert main(args) == 0
    assert main(["predict", str(out), str(milli), "--out", str(tmp_path / "p.csv")]) == 2
    assert "unit `mPa`" in capsys.readouterr().err


@pytest.mark.parametrize("unit", ["BAR", "Bar", "KPa", "MPA"])
def test_a_logger_spelling_of_a_pressure_unit_reads(tmp_path: Path, unit: str) -> None:
    from ebs_surrogate.units import conversion

    path = tmp_path / "rec.csv"
    path.write_text("time,actuator_pressure\n0,1\n0.001,2\n")
    (tmp_path / "manifest.json").write_text(json.dumps(
        {"signals": {"actuator_pressure": {"unit": unit}}}))
    want = conversion(unit, "bar", variable="p").forward(np.array([1.0, 2.0]))
    assert np.array_equal(read_csv(path).signals["actuator_pressure"], want)
    assert want[0] == {"BAR": 1.0, "Bar": 1.0, "KPa": 0.01, "MPA": 10.0}[unit]


def test_a_missing_signal_lists_every_column_of_the_file(tmp_path: Path, capsys) -> None:
    """Since only the columns a command uses are parsed, a missing signal was refused with
    those alone as what the file has (``--inputs: unknown signal `u3`; rec.csv has: u2, y1,
    y2``; a file without the paper's pedal columns 'had' only the two outputs): the message
    lists the file's whole header again, as it did before."""
    from ebs_surrogate.cli import main

    model, csv = _paper_model(tmp_path)
    assert main(["train", "--data", str(csv), "--inputs", "u3,u2", "--outputs", "y1,y2",
                 "--mfs", "1", "--out", str(tmp_path / "x.json")]) == 2
    assert "unknown signal `u3`; rec.csv has: u1, u2, y1, y2" in capsys.readouterr().err
    lines = csv.read_text().splitlines()
    other = tmp_path / "other.csv"
    other.write_text("\n".join([lines[0].replace("u1", "v1")] + lines[1:]) + "\n")
    assert main(["evaluate", str(model), str(other)]) == 2
    assert ("model inputs: unknown signal `u1`; other.csv has: v1, u2, y1, y2"
            in capsys.readouterr().err)
    ds = read_csv(other, keep={"u2"})
    assert ds.columns == ("u2",)
    with pytest.raises(DataError, match=r"unknown signal `u1`; found: v1, u2, y1, y2"):
        ds["u1"]
