"""Third-party plant FMUs: --plant-map, exact unit conversion, plant files (plant_io, units)."""

from __future__ import annotations

import pytest

from ebs_surrogate.cli.common import error_message
from ebs_surrogate.closedloop.controller_io import open_controller
from ebs_surrogate.closedloop.job import run_scenario
from ebs_surrogate.closedloop.plant_io import open_plant
from ebs_surrogate.closedloop.scenarios import load_scenario
from ebs_surrogate.errors import FmuError
from ebs_surrogate.units import conversion

from .slaves import SI_PLANT, build_fmu, set_units

SI_MAP = "plunger_cmd=x_cmd,actuator_pressure=p_sys,actuator_volume=v_disp"


def test_conversions_are_powers_of_ten():
    c = conversion("Pa", "bar", variable="p")
    assert c.exponent == -5 and c.forward(250000.0) == 2.5 and c.backward(2.5) == 250000.0
    assert conversion("m", "mm", variable="x").forward(0.012) == 12.0
    assert conversion("m^3", "cm3", variable="v").forward(5e-6) == pytest.approx(5.0, rel=1e-15)
    assert conversion("MPa", "bar", variable="p").forward(1.5) == 15.0
    assert conversion("mm3", "cm3", variable="v").forward(1500.0) == 1.5
    assert conversion("", "bar", variable="p").identity
    assert conversion("bar", "bar", variable="p").identity


@pytest.mark.parametrize(("unit", "target"), [("psi", "bar"), ("bar", "mm"), ("K", "cm3")])
def test_inexact_or_foreign_units_are_refused(unit, target):
    with pytest.raises(FmuError, match=f"variable `v` has unit `{unit}`, which cannot be "
                                       f"converted exactly to `{target}`"):
        conversion(unit, target, variable="variable `v`")


@pytest.fixture(scope="module")
def si_plant(tmp_path_factory):
    """The physics plant as a third-party FMU: x_cmd in m, p_sys in Pa, v_disp in m3."""
    d = tmp_path_factory.mktemp("si")
    fmu = build_fmu(SI_PLANT, d, cls="SiPlant")
    return set_units(fmu, {"x_cmd": "m", "p_sys": "Pa", "v_disp": "m3"})


@pytest.fixture(scope="module")
def physics(tmp_path_factory):
    with open_plant("physics") as source:
        yield source


def _max_rel_diff(a, b) -> float:
    worst = 0.0
    for x, y in ((a.pressure, b.pressure), (a.command, b.command),
                 (a.outputs["actuator_volume"], b.outputs["actuator_volume"])):
        span = float(x.max() - x.min()) or 1.0
        worst = max(worst, float(abs(x - y).max()) / span)
    return worst


@pytest.mark.parametrize("scenario", ["step_100bar", "release_100_to_10", "abs_modulation"])
def test_mapped_si_plant_equals_the_original(si_plant, physics, scenario):
    sc = load_scenario(scenario)
    with open_controller("nominal") as ctrl, open_plant(str(si_plant), plant_map=SI_MAP) as si:
        mapped = run_scenario(sc, ctrl, si)
        original = run_scenario(sc, ctrl, physics)
    assert mapped.result.ok and original.result.ok
    assert _max_rel_diff(mapped.result, original.result) <= 1e-9
    assert mapped.document["metrics"]["rms_error"] == pytest.approx(
        original.document["metrics"]["rms_error"], rel=1e-9)


def test_plant_file_with_map(si_plant, tmp_path):
    cfg = tmp_path / "plant.toml"
    cfg.write_text(f'fmu = "{si_plant.name}"\n[map]\nplunger_cmd = "x_cmd"\n'
                   'actuator_pressure = "p_sys"\n')
    (tmp_path / si_plant.name).write_bytes(si_plant.read_bytes())
    with open_plant(str(cfg), plant_map="actuator_volume=v_disp") as source:
        assert source.names == {"plunger_cmd": "x_cmd", "actuator_pressure": "p_sys",
                                "actuator_volume": "v_disp"}
    with pytest.raises(FmuError, match="missing output `actuator_volume`"):
        open_plant(str(cfg))


def test_bad_plant_file_names_the_file(tmp_path):
    cfg = tmp_path / "plant.toml"
    cfg.write_text("[fmu\n")
    with pytest.raises(FmuError, match=r"^plant .*plant\.toml: malformed TOML") as info:
        open_plant(str(cfg))
    assert error_message(info.value).startswith("--plant ")
    with pytest.raises(FmuError, match="plant file not found"):
        open_plant(str(tmp_path / "none.toml"))


def test_unmapped_plant_lists_every_missing_variable(si_plant):
    with pytest.raises(FmuError) as info:
        open_plant(str(si_plant))
    msg = str(info.value)
    for name in ("input `plunger_cmd`", "output `actuator_pressure`", "output `actuator_volume`"):
        assert f"missing {name}" in msg
    with pytest.raises(FmuError, match="^plant_map: unknown role `pressure`") as info:
        open_plant(str(si_plant), plant_map="pressure=p_sys")
    assert info.value.argument == "plant_map"
    assert error_message(info.value).startswith("--plant-map: unknown role `pressure`")
    with pytest.raises(FmuError, match="expected ROLE=VARIABLE"):
        open_plant(str(si_plant), plant_map="x_cmd")


def test_unconvertible_unit_is_refused(si_plant, tmp_path):
    bad = tmp_path / "psi.fmu"
    bad.write_bytes(si_plant.read_bytes())
    set_units(bad, {"x_cmd": "m", "p_sys": "psi", "v_disp": "m3"})
    with pytest.raises(FmuError, match="variable `p_sys` \\(for actuator_pressure\\) has unit "
                                       "`psi`, which cannot be converted exactly to `bar`"):
        open_plant(str(bad), plant_map=SI_MAP)
