"""Identification on the reference plant: the issue's accuracy targets, measured honestly."""

from __future__ import annotations

from pathlib import Path

import pytest

from ebs_surrogate.data import read_csv
from ebs_surrogate.identification.evaluation import evaluate_model
from ebs_surrogate.identification.modelfile import load_model
from ebs_surrogate.identification.regressors import PRESETS


@pytest.fixture(scope="module")
def sets(reference_dir: Path):
    return {k: read_csv(reference_dir / f"{k}.csv") for k in ("train", "val1", "val2", "val3")}


@pytest.fixture(scope="module")
def actuator_model(trained_presets):
    """The actuator preset trained by ``ebs-surrogate train`` with its defaults (conftest)."""
    return load_model(trained_presets["actuator"])


@pytest.mark.slow  # trains the full actuator model
@pytest.mark.parametrize("name", ["val1", "val2", "val3"])
def test_actuator_preset_free_run_is_sound_and_beats_the_arx(actuator_model, sets, name):
    # What the default must deliver on any data, not a fit threshold tuned to one seed: a free
    # run that does not run away and is rarely guarded, at least the ARX of the same regressors
    # minus 2 points on each output, and far above it on the strongly nonlinear pressure
    # (the ARX of these regressors scores -2 to 65 % there).
    rep = evaluate_model(actuator_model, sets[name])
    assert not rep["diverged"]
    assert rep["guarded_samples"] < 0.01 * rep["n_samples"]
    for output, m in rep["outputs"].items():
        arx = rep["arx"]["outputs"][output]["fit_percent"]
        assert m["fit_percent"] >= arx - 2.0, (name, output, m["fit_percent"], arx)
    pressure = rep["outputs"]["actuator_pressure"]["fit_percent"]
    assert pressure >= rep["arx"]["outputs"]["actuator_pressure"]["fit_percent"] + 25.0


@pytest.mark.slow
def test_actuator_model_metrics_stored(actuator_model):
    val = actuator_model.metrics["training"][0]["outputs"]
    assert set(val) == {"actuator_pressure", "actuator_volume"}
    assert actuator_model.provenance["data_sha256"]
    assert actuator_model.structure.feeds_back


def test_paper_preset_structure_is_the_papers():
    st = PRESETS["paper"].structure()
    assert st.inputs == ("pedal_travel", "mc_pressure")
    assert st.outputs == ("actuator_volume", "actuator_pressure")
    assert [(t.signal, t.lag, t.plus) for t in st.terms] == [
        ("pedal_travel", 1, ()), ("mc_pressure", 1, ())]
    assert PRESETS["paper"].n_mfs == (4, 4)
    assert not st.feeds_back
