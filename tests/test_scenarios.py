"""Tests of scenario loading, reference profiles and every validation branch."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ebs_surrogate.closedloop.scenario_model import brake_demand, mc_pressure
from ebs_surrogate.closedloop.scenarios import known_scenarios, load_scenario, scenario_dir
from ebs_surrogate.errors import ScenarioError

SHIPPED = [
    "abs_modulation", "hold_50bar", "panic_brake", "ramp_1000barps", "release_100_to_10",
    "sine_sweep", "step_100bar", "step_small",
]
GOOD = """\
description = "test"
duration = 0.2
sample_time = 0.001

[reference]
kind = "step"
initial = 0.0
final = 10.0
t_step = 0.05

[limits]
t90 = { max = 0.1 }
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "case.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_every_shipped_scenario_loads_with_limits():
    assert known_scenarios() == SHIPPED
    for name in SHIPPED:
        sc = load_scenario(name)
        assert sc.name == name and sc.limits and sc.sample_time == 0.001
        r = sc.reference_signal()
        assert r.shape == (sc.n_samples,) and np.all(np.isfinite(r)) and r.min() >= 0.0


def test_sims_scenarios_points_to_package_files():
    sims = Path(__file__).resolve().parents[1] / "sims" / "scenarios"
    assert sims.resolve() == scenario_dir().resolve()


def test_reference_profiles():
    sc = load_scenario("step_100bar")
    t = sc.time()
    r = sc.reference_signal()
    assert r[t < 0.05].max() == 0.0 and r[t >= 0.05].min() == 100.0
    ramp = load_scenario("ramp_1000barps").reference_signal()
    assert np.diff(ramp).max() == pytest.approx(1.0)  # 1000 bar/s at 1 ms
    assert ramp.max() == 150.0
    tri = load_scenario("abs_modulation")
    r = tri.reference_signal()
    assert r.min() == pytest.approx(30.0) and r.max() == pytest.approx(80.0, abs=0.5)
    sweep = load_scenario("sine_sweep").reference_signal()
    assert sweep.min() >= 40.0 - 1e-9 and sweep.max() <= 60.0 + 1e-9
    panic = load_scenario("panic_brake").reference_signal()
    assert panic.max() == pytest.approx(180.0, abs=1e-9)  # the characteristic at full travel
    assert np.argmax(panic >= panic.max() - 1e-9) == pytest.approx(150, abs=1)  # 50 + 100 ms


def test_pedal_maps():
    assert mc_pressure(40.0) == pytest.approx(6.3, abs=0.1)
    assert mc_pressure(80.0) == pytest.approx(27.4, abs=0.1)
    assert mc_pressure(0.0) == 0.0
    s = np.linspace(0, 80, 161)
    d = brake_demand(s, mc_pressure(s))
    assert d[s <= 3].max() == 0.0 and np.all(np.diff(d) >= 0)


def test_pedal_maps_are_the_plants():
    from ebs_surrogate.plant import BrakeCharacteristic, PlantParams
    from ebs_surrogate.plant.pedal import mc_pressure_nominal_bar

    params = PlantParams(pedal_ratio=4.0, char_full_bar=150.0)
    char = BrakeCharacteristic(params)
    s = np.array([0.0, 2.0, 10.0, 35.0, 62.0, 80.0])
    mc = mc_pressure(s, params)
    assert mc.tolist() == [mc_pressure_nominal_bar(params, v) for v in s]
    expected = [char.raw(a, b) for a, b in zip(s, mc, strict=True)]
    assert brake_demand(s, mc, params).tolist() == expected
    assert brake_demand(80.0, mc_pressure(80.0, params), params) == pytest.approx(150.0)


def test_load_by_path(tmp_path):
    sc = load_scenario(_write(tmp_path, GOOD))
    assert sc.name == "case" and sc.step == (0.05, 0.0, 10.0)
    assert sc.limits[0].check(0.05) and not sc.limits[0].check(0.2)


def test_unknown_scenario_lists_known():
    with pytest.raises(ScenarioError, match="unknown scenario `nope`; known: abs_modulation, "):
        load_scenario("nope")


def test_missing_file(tmp_path):
    with pytest.raises(ScenarioError, match="not found"):
        load_scenario("/no/such/file.toml")
    (tmp_path / "dir.toml").mkdir()
    with pytest.raises(ScenarioError, match="dir.toml is a folder, expected a .toml file"):
        load_scenario(tmp_path / "dir.toml")


def test_malformed_toml_names_file_and_line(tmp_path):
    path = _write(tmp_path, GOOD.replace("kind = \"step\"", "kind = step"))
    with pytest.raises(ScenarioError, match=r"case\.toml: malformed TOML: .*line 6"):
        load_scenario(path)


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        ("duration = 0.2\n", "", "missing key `duration`"),
        ("duration = 0.2", 'duration = "long"', "`duration` must be float, got str"),
        ("duration = 0.2", "duration = true", "`duration` must be float, got bool"),
        ("sample_time = 0.001", "sample_time = 1.0", "`sample_time` exceeds `duration`"),
        ("duration = 0.2", "duration = -1.0", "must be positive"),
        ("duration = 0.2", "duration = 0.2005", r"`duration` \(0.2005 s\) is not a whole number "
         r"of sample times \(0.001 s\): 200.5 samples"),
        ('description = "test"', 'description = "test"\ncolour = "red"', "unknown key `colour`"),
        ("t_step = 0.05\n", "", r"missing key `reference.t_step` \(kind 'step'\)"),
        ("t_step = 0.05", 't_step = "soon"', "`t_step` must be float, got str"),
        ("t_step = 0.05", "t_step = 0.05\nwidth = 1.0", "unknown key `reference.width`"),
        ('kind = "step"', 'kind = "wobble"', "unknown `reference.kind` 'wobble'"),
        ('kind = "step"\n', "", "missing key `reference.kind`"),
        ("final = 10.0", "final = 0.0", "`reference.final` equals `reference.initial`"),
        ("t90 = { max = 0.1 }", "t91 = { max = 0.1 }", "unknown limit metric `t91`"),
        ("t90 = { max = 0.1 }", "t90 = 0.1", "`limits.t90` must be a table"),
        ("t90 = { max = 0.1 }", 't90 = { max = "x" }', "`max` must be float, got str"),
        ("t90 = { max = 0.1 }", "t90 = { min = 1.0, max = 0.1 }",
         "`limits.t90` has `min` 1 above `max` 0.1; no value could pass"),
        ("t90 = { max = 0.1 }", "t90 = { max = 0.1 }\n[options]\nnoise_rms = -1.0",
         "must be >= 0"),
        ("t90 = { max = 0.1 }", "t90 = { max = 0.1 }\n[options]\ndelay_samples = 1.5",
         "`delay_samples` must be int, got float"),
        ("t90 = { max = 0.1 }", "t90 = { max = 0.1 }\n[options]\njitter = 1",
         "unknown key `options.jitter`"),
        # times outside the run: the metrics would be empty or null
        ("t_step = 0.05", "t_step = 0.2", r"`reference.t_step` \(0.2 s\) must lie in the run"),
        ("t_step = 0.05", "t_step = -0.01", r"`reference.t_step` \(-0.01 s\) must lie in the run"),
        ("t90 = { max = 0.1 }", "t90 = { max = 0.1 }\n[options]\neval_start = 5.0",
         r"`options.eval_start` \(5 s\) must lie in the run"),
        ("t90 = { max = 0.1 }", "t90 = { max = 0.1 }\n[options]\neval_start = 0.199",
         r"`options.eval_start` \(0.199 s\) leaves 1 sample\(s\) of 0.001 s to score"),
        ('kind = "step"\ninitial = 0.0\nfinal = 10.0\nt_step = 0.05',
         'kind = "triangle"\nlow = 120.0\nhigh = 20.0\nfrequency = 1.0\nt_start = 0.0',
         r"`reference.low` \(120 bar\) must be below `reference.high` \(20 bar\)"),
        # a demand below 0 bar
        ("final = 10.0", "final = -100.0", r"the pressure demand is -100 bar at 0.05 s"),
        # a pedal travel of 0 mm or less: a demand of 0 bar throughout, which tests nothing
        ('kind = "step"\ninitial = 0.0\nfinal = 10.0\nt_step = 0.05',
         'kind = "pedal"\ntravel = -20.0\nt_start = 0.05\nramp_time = 0.1',
         r"`reference.travel` \(-20 mm\) must be positive"),
    ],
)
def test_bad_scenarios(tmp_path, old, new, match):
    assert old in GOOD
    with pytest.raises(ScenarioError, match=match):
        load_scenario(_write(tmp_path, GOOD.replace(old, new)))


def test_a_file_with_a_byte_order_mark_loads(tmp_path):
    """Windows editors save UTF-8 with a BOM: it was `malformed TOML: Invalid statement (at
    line 1, column 1)`, pointing at a character one cannot see."""
    path = tmp_path / "case.toml"
    path.write_bytes(b"\xef\xbb\xbf" + GOOD.replace("\n", "\r\n").encode())
    assert load_scenario(path).description == "test"


def test_missing_reference_table(tmp_path):
    text = GOOD.split("[reference]")[0]
    with pytest.raises(ScenarioError, match=r"missing table `\[reference\]`"):
        load_scenario(_write(tmp_path, text))


def test_step_metric_limits_refused_for_other_kinds(tmp_path):
    text = GOOD.replace('kind = "step"\ninitial = 0.0\nfinal = 10.0\nt_step = 0.05',
                        'kind = "ramp"\ninitial = 0.0\nfinal = 10.0\nrate = 100.0\nt_start = 0.0')
    with pytest.raises(ScenarioError, match="unknown limit metric `t90` for kind 'ramp'"):
        load_scenario(_write(tmp_path, text))


def test_description_defaults_to_the_file_name(tmp_path):
    sc = load_scenario(_write(tmp_path, GOOD.replace('description = "test"\n', "")))
    assert sc.description == "case"


def test_a_sine_sweep_dipping_below_zero_is_refused(tmp_path):
    text = GOOD.split("[reference]")[0] + (
        '[reference]\nkind = "sine_sweep"\nmean = 10.0\namplitude = 15.0\n'
        "f_start = 1.0\nf_end = 20.0\nt_start = 0.0\n")
    with pytest.raises(ScenarioError, match="demands are gauge pressures, 0 bar or more"):
        load_scenario(_write(tmp_path, text))


def test_a_directory_names_the_suite_option(tmp_path, monkeypatch):
    (tmp_path / "suite").mkdir()
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ScenarioError, match=r"`suite` is a directory; .*--suite suite"):
        load_scenario("suite")


def test_unknown_keys_list_the_allowed_ones_as_words(tmp_path):
    # the top-level and [options] lists were Python reprs (['description', 'duration', ...]),
    # the other tables' plain words (kp, ki, kd, ...)
    text = (scenario_dir() / "step_small.toml").read_text()
    path = tmp_path / "s.toml"
    path.write_text("durations = 1\n" + text)
    with pytest.raises(ScenarioError, match=r"unknown key `durations`; allowed: description, "
                       r"duration, limits, options, reference, sample_time$"):
        load_scenario(path)
    path.write_text(text + "\n[options]\nnoise = 0.3\n" if "[options]" not in text
                    else text.replace("[options]", "[options]\nnoise = 0.3"))
    with pytest.raises(ScenarioError, match=r"unknown key `options.noise`; allowed: noise_rms, "
                       r"delay_samples, eval_start$"):
        load_scenario(path)
    ctrl = tmp_path / "c.toml"
    ctrl.write_text("sampletime = 0.001\n[pid]\nkp = 0.02\nki = 1.0\n")
    from ebs_surrogate.closedloop.controller_io import open_controller
    with pytest.raises(ScenarioError, match=r"unknown key `sampletime`; allowed: anti_windup, "
                       r"feedforward, fmu, map, name, pid, prefilter, rate_limit, sample_time, "
                       r"saturation$"):
        open_controller(str(ctrl))
