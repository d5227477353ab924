"""Identification experiment: envelope-covering demands, ``generate --experiment ident``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.data import read_csv, write_csv
from ebs_surrogate.errors import DataError
from ebs_surrogate.plant import generate_ident, generate_steps
from ebs_surrogate.plant.excitation import (
    MAX_DEMAND_BAR,
    SEGMENT_KINDS,
    TOP_MARGIN_BAR,
    ident_demand,
    top_holds,
)
from ebs_surrogate.reporting.envelope_plots import coverage_stats, demand_transitions, plot_coverage


@pytest.fixture(scope="module")
def ident_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ident")
    assert main(["generate", "--experiment", "ident", "--out", str(out), "--seed", "0"]) == 0
    return out


def test_demand_is_seeded_bounded_and_starts_and_ends_at_rest():
    a = ident_demand(30.0, np.random.default_rng(5))
    b = ident_demand(30.0, np.random.default_rng(5))
    c = ident_demand(30.0, np.random.default_rng(6))
    assert a.shape == (30001,) and np.array_equal(a, b) and not np.array_equal(a, c)
    assert a.min() >= 0.0 and a.max() <= MAX_DEMAND_BAR
    assert np.all(a[:200] == 0.0) and np.all(a[-300:] == 0.0)
    with pytest.raises(DataError, match="duration_s"):
        ident_demand(1.0, np.random.default_rng(0))


def test_demand_of_chosen_segment_kinds():
    rng = np.random.default_rng
    assert np.array_equal(ident_demand(20.0, rng(3), kinds=SEGMENT_KINDS),
                          ident_demand(20.0, rng(3)))
    d = ident_demand(60.0, rng(3), kinds=("step", "fast_apply"))
    # Only held levels and the shaped transitions between them: no oscillation or slow ramp.
    tr = demand_transitions(np.arange(d.size) * 1e-3, d)
    big = np.abs(tr[:, 1]) >= 20.0
    assert np.sum(big) >= 40 and np.all(tr[big, 2] >= 2000.0)
    spec = np.abs(np.fft.rfft(d - d.mean())) ** 2
    freq = np.fft.rfftfreq(d.size, 1e-3)
    full = ident_demand(60.0, rng(3))
    spec_full = np.abs(np.fft.rfft(full - full.mean())) ** 2
    share = spec[(freq > 5.0) & (freq < 25.0)].sum() / spec[freq > 0.1].sum()
    share_full = spec_full[(freq > 5.0) & (freq < 25.0)].sum() / spec_full[freq > 0.1].sum()
    assert share < share_full
    with pytest.raises(DataError, match="unknown segment kind 'sine'"):
        ident_demand(20.0, rng(0), kinds=("step", "sine"))
    with pytest.raises(DataError, match="`kinds` is empty"):
        ident_demand(20.0, rng(0), kinds=())


def test_top_holds_hold_every_part_of_the_band_at_the_top():
    d = top_holds(6, np.random.default_rng(4))
    assert np.array_equal(d, top_holds(6, np.random.default_rng(4)))
    assert np.all(d[:200] == 0.0) and np.all(d[-400:] == 0.0)
    assert d.max() <= MAX_DEMAND_BAR + TOP_MARGIN_BAR
    # Plateaus: runs of one value (the shaped demand is exactly flat where it is held).
    edges = np.flatnonzero(np.diff(d) != 0.0) + 1
    starts, stops = np.r_[0, edges], np.r_[edges, d.size]
    long = (stops - starts) >= 1000  # held at least 1 s
    top = d[starts[long]]
    top = top[top >= MAX_DEMAND_BAR - TOP_MARGIN_BAR]
    assert top.size == 6
    # One level in each sixth of the band: the highest is near its top.
    parts = np.floor((top - (MAX_DEMAND_BAR - TOP_MARGIN_BAR)) / (2 * TOP_MARGIN_BAR / 6))
    assert sorted(parts.tolist()) == [0, 1, 2, 3, 4, 5]
    for bad in (0, -1, 2.0, True):
        with pytest.raises(DataError, match="n_holds"):
            top_holds(bad, np.random.default_rng(0))  # type: ignore[arg-type]


def test_steps_record_of_the_default_experiment(reference_dir: Path):
    steps = read_csv(reference_dir / "steps.csv")
    assert 70.0 < steps.duration < 74.0 and steps.sample_time == pytest.approx(1e-3)
    # A demand held at the top of the operating range stays inside the data.
    assert np.mean(steps["actuator_pressure"] > MAX_DEMAND_BAR) > 0.02
    assert {"plunger_cmd", "actuator_pressure", "actuator_volume", "pressure_demand"} <= set(
        steps.signals)
    cov = coverage_stats(steps)
    assert cov["fast_applies_20_80"] >= 5
    # Steps from rest drive the servo error beyond what the pedal maneuvers of train.csv reach.
    train = read_csv(reference_dir / "train.csv")

    def servo_error(ds):
        return ds["plunger_cmd"] - ds["plunger_position"]
    assert servo_error(steps).max() > servo_error(train).max()
    other = generate_steps(1)
    assert not np.array_equal(other["pressure_demand"], steps["pressure_demand"])


def test_demand_covers_the_envelope():
    t = np.arange(90001) * 1e-3
    d = ident_demand(90.0, np.random.default_rng(0))
    tr = demand_transitions(t, d)
    start, size, rate = tr[:, 0], tr[:, 1], tr[:, 2]
    end = start + size
    assert np.sum((start < 2.0) & (end >= 20.0) & (end <= 80.0) & (rate >= 1000.0)) >= 5
    assert np.sum((size < 0) & (end > 5.0)) >= 10  # releases to intermediate levels
    assert np.sum(start > 100.0) >= 10  # steps from high held levels
    assert np.sum(rate < 500.0) >= 3  # slow ramps
    assert np.mean(d > 150.0) > 0.03 and np.mean((d > 0) & (d < 30.0)) > 0.03
    # Oscillations up to 20 Hz: energy above 5 Hz in the demand spectrum.
    spec = np.abs(np.fft.rfft(d - d.mean())) ** 2
    freq = np.fft.rfftfreq(d.size, 1e-3)
    assert spec[(freq > 5.0) & (freq < 25.0)].sum() > 0.005 * spec[freq > 0.1].sum()


def test_generate_ident_files(ident_dir: Path, reference_dir: Path):
    names = sorted(p.name for p in ident_dir.iterdir())
    assert names == ["manifest.json", "train.csv", "val1.csv", "val2.csv", "val3.csv", "val4.csv"]
    for key in ("val1", "val2", "val3"):  # the default validation sets, unchanged
        mine, ref = ident_dir / f"{key}.csv", reference_dir / f"{key}.csv"
        assert mine.read_bytes() == ref.read_bytes(), key
    train = read_csv(ident_dir / "train.csv")
    assert train.duration == pytest.approx(90.0) and train.sample_time == pytest.approx(1e-3)
    assert {"plunger_cmd", "actuator_pressure", "actuator_volume", "pressure_demand"} <= set(
        train.signals)
    assert train["actuator_pressure"].max() > 170.0
    manifest = json.loads((ident_dir / "manifest.json").read_text())
    assert manifest["experiment"] == "ident" and manifest["seed"] == 0
    cov = coverage_stats(train)
    assert cov["fast_applies_20_80"] >= 5 and cov["occupied_cells"] > 0.5


def test_generate_ident_is_deterministic_per_set(ident_dir: Path, tmp_path: Path):
    val4 = generate_ident(0, only=("val4",))
    assert list(val4) == ["val4"]
    write_csv(val4["val4"], tmp_path / "val4.csv")
    assert (tmp_path / "val4.csv").read_bytes() == (ident_dir / "val4.csv").read_bytes()
    other = generate_ident(1, only=("val4",))["val4"]
    assert not np.array_equal(other["pressure_demand"], val4["val4"]["pressure_demand"])
    with pytest.raises(DataError, match="unknown set 'val9'"):
        generate_ident(0, only=("val9",))


def test_coverage_figure(ident_dir: Path, reference_dir: Path):
    fig = plot_coverage({"default": read_csv(reference_dir / "train.csv"),
                         "ident": read_csv(ident_dir / "val4.csv")})
    assert len(fig.axes) == 8  # 2 panels + 2 colour bars per data set


def test_generate_unknown_experiment(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main(["generate", "--experiment", "bogus", "--out", str(tmp_path / "x")])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--experiment" in err and not (tmp_path / "x").exists()
