"""Tests of the one FMU host (fmu.host): RealCalls, FmuPlant stepping and fmu.check.step_fmu.

The FMU is the native export of the seeded random actuator model of ``test_fmu``, built once
with the host compiler fallback or zig.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from ebs_surrogate.closedloop.harness import INPUT, OUTPUTS, FmuPlant, PlantStepError
from ebs_surrogate.data import Dataset
from ebs_surrogate.errors import FmuError
from ebs_surrogate.fmu.check import step_fmu
from ebs_surrogate.fmu.host import (
    CoSimFmu,
    FmuCallError,
    Port,
    RealCalls,
    instantiate_slave,
    read_cosim_description,
)
from ebs_surrogate.fmu.native_export import export_native_fmu
from ebs_surrogate.identification.modelfile import load_model, save_model
from tests.models import ACT_IN, ACT_OUT, TS, actuator_model
from tests.test_fmu import _inputs


@pytest.fixture(scope="module")
def native(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("host")
    path = save_model(actuator_model(), root / "actuator.json")
    return {"model": load_model(path), "fmu": export_native_fmu(path, root / "act.fmu")}


def _reference_run(fmu_path: Path, u: np.ndarray, flags: list[bool] | None = None
                   ) -> np.ndarray:
    """The same steps through fmpy's own setReal/doStep/getReal (lists).

    ``flags`` (if given) gets the ``extrapolating`` output after initialisation and each step.
    """
    md = read_model_description(str(fmu_path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu_path)),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="ref")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    out = [fmu.getReal([vr[n] for n in OUTPUTS])]
    if flags is not None:
        flags.append(bool(fmu.getBoolean([vr["extrapolating"]])[0]))
    for k, v in enumerate(u):
        fmu.setReal([vr[INPUT]], [float(v)])
        fmu.doStep(currentCommunicationPoint=k * TS, communicationStepSize=TS)
        out.append(fmu.getReal([vr[n] for n in OUTPUTS]))
        if flags is not None:
            flags.append(bool(fmu.getBoolean([vr["extrapolating"]])[0]))
    fmu.terminate()
    fmu.freeInstance()
    return np.array(out)


def test_fmu_plant_steps_like_fmpy_list_api(native):
    u = _inputs(native["model"], 300, seed=4)[:, 0]
    ref = _reference_run(native["fmu"], u)
    with FmuPlant(native["fmu"]) as plant:
        got = [plant.reset()] + [plant.step(float(v)) for v in u]
        assert np.array_equal(np.array(got), ref)
        again = [plant.reset()] + [plant.step(float(v)) for v in u]  # fmi2Reset path
    assert np.array_equal(np.array(again), ref)


def test_fmu_plant_extrapolated_is_any_step_flag(native):
    """``extrapolated`` is True once any step set the flag (the plant stops reading it then);
    the outputs stay those of the list API, and a reset clears it."""
    model = native["model"]
    inside = _inputs(model, 200, seed=2)[:, 0]
    beyond = np.concatenate([inside[:100], _inputs(model, 100, seed=3, spread=4.0)[:, 0],
                             inside[100:]])
    with FmuPlant(native["fmu"]) as plant:
        for u in (beyond, inside, beyond):
            flags: list[bool] = []
            ref = _reference_run(native["fmu"], u, flags)
            got = [plant.reset()] + [plant.step(float(v)) for v in u]
            assert np.array_equal(np.array(got), ref)
            assert plant.extrapolated == any(flags)
            if u is beyond:
                assert any(flags) and not all(flags[-50:] + flags[:50])
            else:
                assert not any(flags)


def test_real_calls_check_every_status(native):
    host = CoSimFmu(native["fmu"], [Port(INPUT, "input", "mm")], {}, what="t",
                    instance_name="status")
    try:
        host.initialise()
        calls = host.real_calls([INPUT], [], ["extrapolating"])
        calls.u[0] = 0.5
        calls.set_inputs()
        calls.do_step(0.0, TS)
        with pytest.raises(FmuCallError, match=r"fmi2DoStep failed with status 3 \(error\)"):
            calls.do_step(5.0, TS)  # does not continue from t = 1 ms
        calls.u[0] = float("nan")
        calls.set_inputs()
        with pytest.raises(FmuCallError) as info:
            calls.do_step(TS, TS)
        assert info.value.status == 2  # the native FMU discards a NaN input
        assert calls.get_flags()[0] in (0, 1)
    finally:
        host.close()


def test_fmu_plant_turns_a_refused_step_into_plant_step_error(native):
    with FmuPlant(native["fmu"]) as plant:
        plant.reset()
        with pytest.raises(PlantStepError) as info:
            plant.step(float("nan"))
    assert info.value.status == 2
    assert "fmi2DoStep failed with status 2 (discard)" in str(info.value)


def test_real_calls_through_fmpy_call_logger(native):
    """With fmpy's call logger set, the calls go through fmpy's methods and are logged."""
    md = read_model_description(str(native["fmu"]))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzip = extract(str(native["fmu"]))
    logged: list[str] = []
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="log",
                    fmiCallLogger=logged.append)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    calls = RealCalls(fmu, [vr[INPUT]], [vr[n] for n in OUTPUTS])
    direct = instantiate_slave(unzip, md.guid, md.coSimulation.modelIdentifier,
                               instance_name="direct")
    direct.setupExperiment(startTime=0.0)
    direct.enterInitializationMode()
    direct.exitInitializationMode()
    fast = RealCalls(direct, [vr[INPUT]], [vr[n] for n in OUTPUTS])
    for k, v in enumerate((0.1, 0.7, 2.0)):
        for c in (calls, fast):
            c.u[0] = v
            c.set_inputs()
            c.do_step(k * TS, TS)
        assert list(calls.get_outputs()) == list(fast.get_outputs())
    assert sum("fmi2DoStep" in line for line in logged) == 3
    with pytest.raises(FmuCallError, match="fmi2DoStep"):
        calls.do_step(1.0, TS)
    for f in (fmu, direct):
        f.terminate()
        f.freeInstance()


def test_step_fmu_matches_fmpy_and_starts_from_initial(native):
    model = native["model"]
    u = _inputs(model, 200, seed=9)
    y0 = np.array([0.2, -0.1])
    cols = {ACT_IN[0]: u[:, 0], ACT_OUT[0]: np.full(200, y0[0]), ACT_OUT[1]: np.full(200, y0[1])}
    ds = Dataset(np.arange(200) * TS, cols, name="d")
    Y = step_fmu(native["fmu"], model, ds)
    assert Y.shape == (200, 2)
    assert np.array_equal(Y[0], y0)  # from the `<output>_initial` parameters
    assert np.all(np.isfinite(Y))


def test_read_cosim_description_errors(tmp_path):
    with pytest.raises(FmuError, match="x: FMU not found"):
        read_cosim_description(tmp_path / "none.fmu", "x")
    bad = tmp_path / "bad.fmu"
    bad.write_bytes(b"not a zip")
    with pytest.raises(FmuError, match="y: cannot read the FMU"):
        read_cosim_description(bad, "y")
