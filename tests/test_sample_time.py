"""The sample time of data files: manifest, ``--sample-time``, or the rounded median step.

Also files without a ``time`` column (they need ``--sample-time``) and the ``--help`` of every
command (a ``%`` in a help string once crashed it).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ebs_surrogate.cli import build_parser, main
from ebs_surrogate.cli.common import error_message
from ebs_surrogate.data import read_csv, read_dataset, rounded_step
from ebs_surrogate.errors import DataError


def _write(path: Path, n: int = 3000, ts: float = 1e-3, *, time: bool = True) -> Path:
    k = np.arange(n)
    u = np.sin(k / 50.0)
    rows = [f"{t:.6f},{a:.9g}" if time else f"{a:.9g}" for t, a in zip(k * ts, u, strict=True)]
    path.write_text(("time,pedal_travel\n" if time else "pedal_travel\n") + "\n".join(rows) + "\n")
    return path


def test_six_decimal_time_column_gives_the_exact_sample_time(tmp_path: Path) -> None:
    ds = read_csv(_write(tmp_path / "a.csv", n=60_001))
    assert float(np.median(np.diff(ds.time))) != 0.001  # what the old median rule returned
    assert ds.sample_time == 0.001


@pytest.mark.parametrize("ts", [1e-3, 2e-3, 5e-4, 1e-2, 7e-4])
def test_rounded_step(ts: float) -> None:
    time = np.round(np.arange(10_000) * ts, 6)  # what a 6-decimal CSV holds
    assert rounded_step(time) == round(ts, 6)


@pytest.mark.parametrize("hz", [3, 30, 300])
@pytest.mark.parametrize("decimals", [6, None])
def test_a_whole_number_of_hertz_is_its_exact_sample_time(hz: int, decimals: int | None) -> None:
    """30 Hz stamped to 6 decimals (steps of 0.033333 s, which drift from the stamps by 3.3e-7 s
    per sample) or at full precision is 1/30 s, not 0.033333 or 0.0333333333333."""
    time = np.arange(10_000) / hz
    assert rounded_step(time if decimals is None else np.round(time, decimals)) == 1.0 / hz


@pytest.mark.parametrize("fmt", ["%.6g", "%.7g", "%.10g", "%.17g"])
@pytest.mark.parametrize("n", [2000, 6000, 60_000])
def test_significant_digit_stamps_give_the_whole_number_of_hertz(fmt: str, n: int) -> None:
    """Stamps written with a fixed number of significant digits (``%.10g``) have more decimals
    near 0 than later on; 750 Hz is 1/750 s whatever the record's length, so a training and a
    validation record of other lengths agree."""
    time = np.array([float(fmt % (k / 750)) for k in range(n)])
    assert rounded_step(time) == 1 / 750


def test_significant_digit_stamps_of_another_rate_keep_their_step() -> None:
    time = np.array([float("%.10g" % (k * 0.0013337)) for k in range(6000)])
    assert rounded_step(time) == 0.0013337


def test_records_of_other_lengths_read_alike(tmp_path: Path) -> None:
    for name, n in (("a.csv", 6000), ("b.csv", 2000)):
        rows = [f"{k / 750:.10g},{np.sin(k / 50.0):.9g}" for k in range(n)]
        (tmp_path / name).write_text("time,pedal_travel\n" + "\n".join(rows) + "\n")
    assert read_csv(tmp_path / "a.csv").sample_time == read_csv(tmp_path / "b.csv").sample_time


def test_a_message_about_two_sample_times_tells_them_apart() -> None:
    from ebs_surrogate.units import distinct

    assert distinct(1 / 750, 0.001333333333) == ("0.0013333333333", "0.001333333333")
    assert distinct(0.001, 0.002) == ("0.001", "0.002")


def test_manifest_sample_time_is_used(tmp_path: Path) -> None:
    (tmp_path / "manifest.json").write_text(json.dumps({"sample_time": 0.001}))
    assert read_csv(_write(tmp_path / "a.csv")).sample_time == 0.001


def test_resampled_data_have_one_over_the_rate(tmp_path: Path) -> None:
    assert read_csv(_write(tmp_path / "a.csv"), resample=400.0).sample_time == 1 / 400.0


def test_file_without_time_column_takes_sample_time(tmp_path: Path) -> None:
    path = _write(tmp_path / "a.csv", ts=2e-3, time=False)
    ds = read_dataset(path, sample_time=2e-3)
    assert ds.columns == ("pedal_travel",)
    assert ds.sample_time == 2e-3
    np.testing.assert_array_equal(ds.time, np.arange(3000) * 2e-3)
    with pytest.raises(DataError, match="missing `time` column.*pass `sample_time` in s") as info:
        read_csv(path)
    assert info.value.argument == "sample_time"
    assert error_message(info.value).endswith("pass --sample-time in seconds")


def test_sample_time_must_agree(tmp_path: Path) -> None:
    # The library names the argument `sample_time`; the command line names --sample-time.
    with pytest.raises(DataError, match=r"differs from `sample_time` \(0.002 s\)") as info:
        read_csv(_write(tmp_path / "a.csv"), sample_time=2e-3)
    assert error_message(info.value).endswith("differs from --sample-time (0.002 s)")
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "manifest.json").write_text(json.dumps({"sample_time": 0.001}))
    with pytest.raises(DataError, match="`sample_time` 0.002 s differs from the manifest's "
                       "sample time 0.001 s") as info:
        read_csv(_write(tmp_path / "b" / "a.csv", time=False), sample_time=2e-3)
    assert "a.csv: --sample-time 0.002 s differs from" in error_message(info.value)
    with pytest.raises(DataError, match="^`sample_time` must be a positive") as info:
        read_csv(_write(tmp_path / "a.csv"), sample_time=-1.0)
    assert error_message(info.value).startswith("--sample-time must be a positive")
    # the manifest's own `sample_time` key is not the argument: no flag there
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "manifest.json").write_text(json.dumps({"sample_time": 0.002}))
    with pytest.raises(DataError, match="differs from `sample_time` in ") as info:
        read_csv(_write(tmp_path / "c" / "a.csv"))
    assert info.value.argument is None and "--" not in error_message(info.value)


def test_cli_train_without_time_column(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                       ) -> None:
    n = 4000
    k = np.arange(n)
    u = np.sin(k / 40.0) + 0.3 * np.sin(k / 7.0)
    y = np.concatenate([[0.0], 0.5 * u[:-1]])
    (tmp_path / "d.csv").write_text(
        "pedal_travel,actuator_pressure\n"
        + "\n".join(f"{a:.9g},{b:.9g}" for a, b in zip(u, y, strict=True)) + "\n")
    out = tmp_path / "m.json"
    argv = ["train", "--data", str(tmp_path / "d.csv"), "--inputs", "pedal_travel",
            "--outputs", "actuator_pressure", "--mfs", "2", "--max-iter", "3", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--sample-time" in err and "Traceback" not in err and len(err.splitlines()) == 1
    assert not out.exists()
    assert main([*argv, "--sample-time", "0.002"]) == 0
    assert json.loads(out.read_text())["sample_time"] == 0.002
    code = main(["evaluate", str(out), str(tmp_path / "d.csv"), "--sample-time", "0.002"])
    assert code == 0


def _subcommands() -> list[str]:
    parser = build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return sorted(action.choices)  # type: ignore[arg-type]


@pytest.mark.parametrize("command", [None, *_subcommands()])
def test_help_of_every_command(command: str | None, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--help"] if command is None else [command, "--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: ebs-surrogate")
    if command is None:
        assert "fit %, RMSE" in out
