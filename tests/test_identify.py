"""Identification on the reference plant: the issue's accuracy targets, measured honestly."""

from __future__ import annotations

from pathlib import Path

import pytest

from ebs_surrogate.data import read_csv
from ebs_surrogate.identify import evaluate_model
from ebs_surrogate.modelfile import load_model
from ebs_surrogate.regressors import PRESETS


@pytest.fixture(scope="module")
def sets(reference_dir: Path):
    return {k: read_csv(reference_dir / f"{k}.csv") for k in ("train", "val1", "val2", "val3")}


@pytest.fixture(scope="module")
def actuator_model(trained_presets):
    """The actuator preset trained by ``ebs-surrogate train`` with its defaults (conftest)."""
    return load_model(trained_presets["actuator"])


@pytest.mark.slow  # trains the full actuator model
@pytest.mark.parametrize("name", ["val1", "val2", "val3"])
def test_actuator_preset_free_run_fit_at_least_97(actuator_model, sets, name):
    rep = evaluate_model(actuator_model, sets[name])
    for output, m in rep["outputs"].items():
        assert m["fit_percent"] >= 97.0, (name, output, m["fit_percent"])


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
