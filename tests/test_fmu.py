"""Integration tests of the FMI 2.0 co-simulation FMUs (fmu_export + the pythonfmu slaves).

The surrogate FMUs are built from small `NarxModel`s with seeded random CANFIS parameters (no
training needed); the physics FMU is tested only when ``ebs_surrogate.plant`` is available.
"""

from __future__ import annotations

import ctypes
import gc
import hashlib
import json
import math
import re
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.validation import validate_fmu

from ebs_surrogate.cli.common import error_message
from ebs_surrogate.errors import DataError, FmuError, ModelFileError
from ebs_surrogate.fmu.export import export_model_fmu, model_identifier
from ebs_surrogate.runtime import canfis, narx
from tests.models import ACT_IN, ACT_OUT, PAPER_IN, PAPER_OUT, UNITS

# Every test here builds or runs FMUs.
pytestmark = pytest.mark.slow

TS = 1e-3


_LOGGERS: list[Any] = []


class Slave:
    """One FMU2Slave instance with a log-collecting logger."""

    _unzipped: dict[Path, str] = {}

    def __init__(self, fmu: Path, name: str = "inst", *, start: bool = True) -> None:
        self.md = read_model_description(str(fmu))
        if fmu not in Slave._unzipped:
            Slave._unzipped[fmu] = extract(str(fmu))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = []

        def logger(env: Any, inst: Any, status: int, category: Any, msg: bytes) -> None:
            self.messages.append((status, msg.decode()))

        self.cb = fmi2CallbackFunctions()
        self.cb.logger = fmi2CallbackLoggerTYPE(logger)
        self.cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(_calloc)
        self.cb.freeMemory = fmi2CallbackFreeMemoryTYPE(_free)
        from fmpy.logging import addLoggerProxy

        addLoggerProxy(ctypes.byref(self.cb))
        # fmpy's proxy keeps one process-wide pointer to the last logger registered: keep that
        # one alive beyond this instance, or a later FMU that logs (through fmpy's default
        # callbacks, which use the same proxy) calls a freed ctypes callback and crashes.
        _LOGGERS[:] = [self.cb]
        self.fmu = FMU2Slave(
            guid=self.md.guid, unzipDirectory=Slave._unzipped[fmu],
            modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name,
        )
        self.fmu.instantiate(callbacks=self.cb, loggingOn=True)
        if start:
            self.start()

    def start(self, start_time: float = 0.0, **params: Any) -> None:
        self.fmu.setupExperiment(startTime=start_time)
        self.fmu.enterInitializationMode()
        for key, value in params.items():
            if isinstance(value, bool):
                self.fmu.setBoolean([self.vr[key]], [value])
            else:
                self.fmu.setReal([self.vr[key]], [float(value)])
        self.fmu.exitInitializationMode()

    def get(self, names: tuple[str, ...]) -> list[float]:
        return self.fmu.getReal([self.vr[n] for n in names])

    def set(self, names: tuple[str, ...], values: Any) -> None:
        self.fmu.setReal([self.vr[n] for n in names], [float(v) for v in values])

    def extrapolating(self) -> bool:
        return bool(self.fmu.getBoolean([self.vr["extrapolating"]])[0])

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


_libc = ctypes.CDLL(None)
_libc.calloc.restype = ctypes.c_void_p
_libc.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
_libc.free.argtypes = [ctypes.c_void_p]


def _calloc(n: int, size: int) -> int:
    return _libc.calloc(n, size)


def _free(ptr: int) -> None:
    _libc.free(ptr)


@pytest.fixture()
def slave_factory() -> Iterator[Any]:
    made: list[Slave] = []

    def make(fmu: Path, name: str = "inst", **kw: Any) -> Slave:
        s = Slave(fmu, name, **kw)
        made.append(s)
        return s

    yield make
    for s in made:
        s.close()


def _inputs(model: narx.NarxModel, n: int, seed: int, spread: float = 1.0) -> np.ndarray:
    """Piecewise-constant random inputs inside (spread=1) or beyond the training range."""
    rng = np.random.default_rng(seed)
    st = model.structure
    lo = np.array([model.lower[[t.signal for t in st.terms].index(s)] for s in st.inputs])
    hi = np.array([model.upper[[t.signal for t in st.terms].index(s)] for s in st.inputs])
    mid, half = (lo + hi) / 2, spread * (hi - lo) / 2
    levels = rng.uniform(mid - half, mid + half, size=(n // 10 + 1, len(st.inputs)))
    return np.repeat(levels, 10, axis=0)[:n]


def _run_fmpy(s: Slave, model: narx.NarxModel, U: np.ndarray, h: float = TS) -> np.ndarray:
    st = model.structure
    Y = np.empty((len(U), len(st.outputs)))
    Y[0] = s.get(st.outputs)
    for k in range(1, len(U)):
        s.set(st.inputs, U[k - 1])
        s.fmu.doStep((k - 1) * TS, h)
        Y[k] = s.get(st.outputs)
    return Y


def _close(a: np.ndarray, b: np.ndarray) -> None:
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-300)


# -- build and model description ------------------------------------------------------------


@pytest.mark.parametrize("key", ["paper", "actuator"])
def test_surrogate_fmu_validates_with_complete_description(fmus: dict, key: str) -> None:
    fmu, model = fmus[key]["fmu"], fmus[key]["model"]
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    assert md.fmiVersion == "2.0" and md.coSimulation is not None
    assert md.coSimulation.modelIdentifier == model_identifier(model.name)
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    assert md.defaultExperiment.stepSize == repr(model.sample_time) or float(
        md.defaultExperiment.stepSize) == model.sample_time
    vars_ = {v.name: v for v in md.modelVariables}
    for name in model.structure.inputs:
        assert vars_[name].causality == "input" and vars_[name].unit == UNITS[name]
    for name, y0 in zip(model.structure.outputs, model.initial_outputs, strict=True):
        assert vars_[name].causality == "output" and vars_[name].unit == UNITS[name]
        assert float(vars_[f"{name}_initial"].start) == y0  # exact round trip
    assert vars_["extrapolating"].type == "Boolean" and vars_["extrapolating"].causality == "output"
    assert vars_["clamp_inputs"].causality == "parameter"
    assert {u.name for u in md.unitDefinitions} >= {UNITS[n] for n in model.structure.outputs}
    assert all(u.dependencies == [] for u in md.outputs)
    # every output is calculated: the model's from its `*_initial`, `extrapolating` from nothing
    assert [(u.variable.name, [d.name for d in u.dependencies]) for u in md.initialUnknowns] == [
        (n, [f"{n}_initial"]) for n in model.structure.outputs] + [("extrapolating", [])]
    with zipfile.ZipFile(fmu) as z:
        names = z.namelist()
    runtime = {Path(n).name for n in names if "/ebs_runtime_" in n}
    assert {"canfis.py", "narx.py"} <= runtime and "resources/model.json" in names
    pkg = Path(narx.__file__).parent
    with zipfile.ZipFile(fmu) as z:
        shipped = next(n for n in names if n.endswith("/narx.py"))
        assert z.read(shipped) == (pkg / "narx.py").read_bytes()


def test_model_identifier_is_a_c_identifier() -> None:
    assert model_identifier("paper n=4") == "paper_n_4"
    assert model_identifier("4wheel") == "m_4wheel"
    assert model_identifier("") == "m_"
    long_a, long_b = model_identifier("n" * 3000 + "a"), model_identifier("n" * 3000 + "b")
    assert len(long_a) == len(long_b) == 64 and long_a != long_b
    assert model_identifier("n" * 64) == "n" * 64  # as long as it may be: kept


def test_export_rejects_bad_input(tmp_path: Path, fmus: dict) -> None:
    with pytest.raises(ModelFileError, match="not found"):
        export_model_fmu(tmp_path / "missing.json", tmp_path / "x.fmu")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ModelFileError, match="JSON error"):
        export_model_fmu(bad, tmp_path / "x.fmu")
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(DataError, match=f"^out_path {re.escape(str(blocker))}: ") as info:
        export_model_fmu(fmus["paper"]["json"], blocker / "x.fmu")
    assert error_message(info.value).startswith(f"--out {blocker}: ")
    with pytest.raises(DataError, match=r"\.fmu"):
        export_model_fmu(fmus["paper"]["json"], tmp_path / "x.zip")
    assert not list(tmp_path.glob("*.fmu")) and not list(tmp_path.glob(".x.fmu*"))
    # A model name no model description can hold is refused when the model file is read.
    doc = json.loads(Path(fmus["paper"]["json"]).read_text())
    doc["name"] = "pa\u0000per"
    named = tmp_path / "named.json"
    named.write_text(json.dumps(doc))
    with pytest.raises(ModelFileError, match="control character"):
        export_model_fmu(named, tmp_path / "x.fmu")


def test_a_failed_export_removes_the_folders_it_made(tmp_path: Path, fmus: dict,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    import ebs_surrogate.fmu.export as export

    def failing(*args: Any, **kwargs: Any) -> Any:
        raise FmuError("pythonfmu could not build x.fmu")

    monkeypatch.setattr(export, "_runtime_package", failing)  # runs after the folder is made
    with pytest.raises(FmuError):
        export_model_fmu(fmus["paper"]["json"], tmp_path / "new" / "deeper" / "x.fmu")
    assert list(tmp_path.iterdir()) == []


def test_the_guid_is_the_same_at_every_export_of_one_model(tmp_path: Path, fmus: dict) -> None:
    """pythonfmu draws a time-based GUID; a host or SSP file pinning it must survive a
    re-export of the same model file, and two models must never share one."""
    again = export_model_fmu(fmus["paper"]["json"], tmp_path / "again.fmu")
    guids = {key: read_model_description(str(f["fmu"])).guid for key, f in fmus.items()}
    assert read_model_description(str(again)).guid == guids["paper"]
    assert len(set(guids.values())) == len(guids)
    assert b"generationDateAndTime" not in zipfile.ZipFile(again).read("modelDescription.xml")


def test_the_same_model_file_gives_a_byte_identical_fmu_at_any_time(
        tmp_path: Path, fmus: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    """pythonfmu stamps each zip entry with the build time; the FMU does not carry it."""
    import time

    first = export_model_fmu(fmus["paper"]["json"], tmp_path / "first.fmu")
    later = time.localtime(time.time() + 86_400.0 * 400)  # another day, another year
    monkeypatch.setattr(time, "localtime", lambda *_: later)
    second = export_model_fmu(fmus["paper"]["json"], tmp_path / "second.fmu")
    assert first.read_bytes() == second.read_bytes()
    assert {i.date_time for i in zipfile.ZipFile(second).infolist()} == {(1980, 1, 1, 0, 0, 0)}


@pytest.mark.parametrize("runtime", ["pythonfmu", "native"])
@pytest.mark.parametrize(("inputs", "outputs", "why"), [
    (("in-1",), ("y",), "cannot be an FMU variable name"),
    (("u",), ("2y",), "cannot be an FMU variable name"),
    (("u",), ("extrapolating",), "clashes with the FMU variable"),
    (("y_initial",), ("y",), "clashes with the FMU variable"),
    # an output's parameter y_initial must be a name too (fmpy's validation refused the built
    # FMU: '"y[1]_initial" ... is not a legal variable name')
    (("u",), ("y[1]",), "its parameter `y\\[1\\]_initial` is not"),
])
def test_export_refuses_signal_names_that_cannot_be_variables(
        tmp_path: Path, runtime: str, inputs: tuple[str, ...], outputs: tuple[str, ...],
        why: str) -> None:
    from ebs_surrogate.errors import FmuError
    from ebs_surrogate.identification.modelfile import save_model
    from tests.models import random_model

    model = random_model("names", (2, 2), inputs, outputs, [(inputs[0], 1), (outputs[0], 1)],
                         seed=2, lo=[0.0, 0.0], hi=[1.0, 1.0])
    save_model(model, tmp_path / "m.json")
    with pytest.raises(FmuError, match=why) as info:  # before anything is compiled
        export_model_fmu(tmp_path / "m.json", tmp_path / "x.fmu", runtime=runtime)
    bad = next(n for n in (*inputs, *outputs) if n in ("in-1", "2y", "extrapolating",
                                                        "y_initial", "y[1]"))
    assert "\n" not in str(info.value) and repr(bad) in str(info.value)
    assert not list(tmp_path.glob("*.fmu")) and not list(tmp_path.glob(".x.fmu*"))


# -- numerical equivalence with narx.simulate -------------------------------------------------


@pytest.mark.parametrize("key", ["paper", "actuator"])
def test_fmpy_stepping_equals_simulate(fmus: dict, slave_factory: Any, key: str) -> None:
    model = fmus[key]["model"]
    U = _inputs(model, 400, seed=3)
    Y_ref, flags = narx.simulate(model, U)
    s = slave_factory(fmus[key]["fmu"])
    _close(_run_fmpy(s, model, U), Y_ref)


@pytest.mark.parametrize("key", ["actuator", "large"])
def test_both_evaluator_paths_step_as_simulate(fmus: dict, slave_factory: Any, key: str) -> None:
    """Straight-line Python (the actuator) and numpy (the large model), beyond the range too."""
    model = fmus[key]["model"]
    coeffs = model.params.n_rules * model.params.n_outputs * (model.params.n_inputs + 1)
    assert (coeffs <= canfis.STRAIGHT_LINE_LIMIT) == (key == "actuator")
    U = _inputs(model, 300, seed=9, spread=2.0)
    Y_ref, flags = narx.simulate(model, U)
    assert flags.any()
    _close(_run_fmpy(slave_factory(fmus[key]["fmu"]), model, U), Y_ref)


@pytest.mark.parametrize("key", ["paper", "actuator"])
@pytest.mark.parametrize("clamp", [False, True])
def test_clamp_parameter(fmus: dict, slave_factory: Any, key: str, clamp: bool) -> None:
    model = fmus[key]["model"]
    U = _inputs(model, 200, seed=4, spread=2.0)
    Y_ref, flags = narx.simulate(model, U, clamp=clamp)
    assert flags.any()
    s = slave_factory(fmus[key]["fmu"], start=False)
    s.start(clamp_inputs=clamp)
    Y = np.empty_like(Y_ref)
    ext = np.zeros(len(U), dtype=bool)
    Y[0] = s.get(model.structure.outputs)
    for k in range(1, len(U)):
        s.set(model.structure.inputs, U[k - 1])
        s.fmu.doStep((k - 1) * TS, TS)
        Y[k] = s.get(model.structure.outputs)
        ext[k] = s.extrapolating()
    _close(Y, Y_ref)
    np.testing.assert_array_equal(ext, flags)
    # one warning per excursion, not per step
    excursions = int(np.sum(flags[1:] & ~flags[:-1]))
    warnings = [m for st, m in s.messages if st == 1 and "training range" in m]
    assert len(warnings) == excursions > 0
    assert ("clamped" if clamp else "extrapolating") in warnings[0]
    if key == "paper":  # plain input terms: the warning names each one outside, with its value
        st, k = model.structure, int(np.argmax(flags))
        held = {t.signal: U[k - 1, st.inputs.index(t.signal)] for t in st.terms}
        outside = [f"{t.signal}={held[t.signal]:g} " for j, t in enumerate(st.terms)
                   if not model.lower[j] <= held[t.signal] <= model.upper[j]]
        assert outside and all(o in warnings[0] for o in outside), warnings[0]


def test_initial_output_parameters(fmus: dict, slave_factory: Any) -> None:
    model = fmus["actuator"]["model"]
    y0 = np.array([1.25, -0.5])
    s = slave_factory(fmus["actuator"]["fmu"], start=False)
    s.start(**{f"{n}_initial": v for n, v in zip(ACT_OUT, y0, strict=True)})
    assert s.get(ACT_OUT) == list(y0)
    U = _inputs(model, 50, seed=5)
    _close(_run_fmpy(s, model, U), narx.simulate(model, U, y0=y0)[0])


def test_libcosimpy_equals_simulate(fmus: dict) -> None:
    cosim = pytest.importorskip("libcosimpy.CosimExecution")
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    model = fmus["actuator"]["model"]
    U = _inputs(model, 300, seed=6)
    Y_ref, _ = narx.simulate(model, U)
    md = read_model_description(str(fmus["actuator"]["fmu"]))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    ex = cosim.CosimExecution.from_step_size(step_size=int(round(TS * 1e9)))
    idx = ex.add_local_slave(CosimLocalSlave(fmu_path=str(fmus["actuator"]["fmu"]),
                                             instance_name="act"))
    obs = CosimObserver.create_last_value()
    man = CosimManipulator.create_override()
    ex.add_observer(obs)
    ex.add_manipulator(man)
    out_vrs = [vr[n] for n in ACT_OUT]
    Y = np.empty_like(Y_ref)
    for k in range(1, len(U)):
        man.slave_real_values(idx, [vr["plunger_cmd"]], [float(U[k - 1, 0])])
        assert ex.step()
        Y[k] = obs.last_real_values(idx, out_vrs)
    _close(Y[1:], Y_ref[1:])


@pytest.mark.parametrize("key", ["paper", "actuator"])
def test_fmpy_simulate_fmu_with_input_table(fmus: dict, key: str) -> None:
    model = fmus[key]["model"]
    st = model.structure
    U = _inputs(model, 300, seed=7)
    Y_ref, _ = narx.simulate(model, U)
    table = np.zeros(len(U), dtype=[("time", float)] + [(n, float) for n in st.inputs])
    table["time"] = np.arange(len(U)) * TS
    for j, n in enumerate(st.inputs):
        table[n] = U[:, j]
    res = simulate_fmu(
        str(fmus[key]["fmu"]), start_time=0.0, stop_time=(len(U) - 1) * TS, step_size=TS,
        output_interval=TS, input=table, output=list(st.outputs),
    )
    assert len(res) == len(U)
    _close(np.column_stack([res[n] for n in st.outputs]), Y_ref)


# -- timing -------------------------------------------------------------------------------------


@pytest.mark.parametrize("factor", [1, 10, 0.5, "variable", "ns-grid"])
def test_any_communication_step_size(fmus: dict, slave_factory: Any, factor: Any) -> None:
    """Inputs change every 10 samples; sample them at multiples of 10 Ts."""
    model = fmus["actuator"]["model"]
    U = _inputs(model, 400, seed=8)
    Y_ref, _ = narx.simulate(model, U)
    s = slave_factory(fmus["actuator"]["fmu"])
    rng = np.random.default_rng(9)
    got = {}
    t_ns, k_ns = 0, 1_000_000  # nanosecond grid like libcosim / C masters
    t = 0.0
    for block in range(len(U) // 10 - 1):
        s.set(ACT_IN, U[block * 10])
        end = (block + 1) * 10 * TS
        if factor == "ns-grid":
            for _ in range(10):
                s.fmu.doStep(t_ns * 1e-9, (t_ns + k_ns) * 1e-9 - t_ns * 1e-9)
                t_ns += k_ns
            t = t_ns * 1e-9
        else:
            while t < end - 1e-12:
                if factor == "variable":
                    h = min(float(rng.choice([0.3, 1.0, 2.5, 7.0])) * TS, end - t)
                else:
                    h = float(factor) * TS
                s.fmu.doStep(t, h)
                t += h
        got[(block + 1) * 10] = s.get(ACT_OUT)
    for k, y in got.items():
        _close(np.asarray(y), Y_ref[k])


def test_no_drift_over_long_runs_with_inexact_steps(fmus: dict, slave_factory: Any) -> None:
    """0.1 s steps accumulated as floats (0.30000000000000004, 0.0999...98) still hit 100 Ts."""
    model = fmus["paper"]["model"]
    s = slave_factory(fmus["paper"]["fmu"])
    U = np.tile([[5.0, 2.5]], (5001, 1))
    Y_ref, _ = narx.simulate(model, U)
    t = 0.0
    s.set(PAPER_IN, U[0])
    for _ in range(50):
        s.fmu.doStep(t, 0.1)
        t += 0.1
    _close(np.asarray(s.get(PAPER_OUT)), Y_ref[5000])


def _switch_run(s: Slave, h: float, t_switch: float, low: float, high: float,
                n: int) -> dict[int, list[float]]:
    """Step ``s`` by ``h`` for ``n`` samples, the input ``high`` from ``t_switch`` on; the outputs
    at every sample instant."""
    out, t = {}, 0.0
    for _ in range(round(n * TS / h)):
        s.set(ACT_IN, [high if t >= t_switch - 1e-12 else low])
        s.fmu.doStep(t, h)
        t += h
        k = round(t / TS)
        if abs(t / TS - k) < 1e-6:
            out[k] = s.get(ACT_OUT)
    return out


@pytest.mark.parametrize("which", ["actuator", "physics"])
def test_an_input_set_between_two_instants_acts_from_the_next(
        fmus: dict, physics_fmu: Path, slave_factory: Any, which: str) -> None:
    """A host at Ts/2 that sets the input at 10.5 Ts gets, at every instant, the outputs of a
    host at Ts that sets it at 11 Ts (the sampled plant's), not of one that sets it at 10 Ts."""
    fmu = physics_fmu if which == "physics" else fmus["actuator"]["fmu"]
    low, high = 0.0, 5.0
    half = _switch_run(slave_factory(fmu, "half"), TS / 2, 10.5 * TS, low, high, 16)
    late = _switch_run(slave_factory(fmu, "late"), TS, 11 * TS, low, high, 16)
    early = _switch_run(slave_factory(fmu, "early"), TS, 10 * TS, low, high, 16)
    assert half == late
    assert half[12] != early[12]  # the input does act, one instant later


@pytest.mark.parametrize("which", ["actuator", "physics"])
def test_a_non_finite_input_is_refused_before_it_is_latched_between_two_instants(
        fmus: dict, physics_fmu: Path, slave_factory: Any, which: str) -> None:
    """NaN set at 10 Ts: the step to 10.5 Ts, which would latch it for the sample under way, is
    discarded, naming it, and changes nothing; with a finite input set, the same steps go on as
    in an instance that never saw the NaN (latched, the NaN used to refuse every later step)."""
    fmu = physics_fmu if which == "physics" else fmus["actuator"]["fmu"]
    # the second logger registered gets the messages (fmpy's proxy keeps one)
    ref, s = slave_factory(fmu, "ref"), slave_factory(fmu, "s")
    t = 0.0
    for _ in range(10):
        for x in (s, ref):
            x.set(ACT_IN, [1.0])
            x.fmu.doStep(t, TS)
        t += TS
    y = s.get(ACT_OUT)
    s.set(ACT_IN, [float("nan")])
    with pytest.raises(FMICallException) as err:
        s.fmu.doStep(t, TS / 2)  # would reach no instant and latch the NaN
    assert err.value.status == 2  # fmi2Discard
    assert s.get(ACT_OUT) == y
    assert any("input `plunger_cmd` is nan" in m for _, m in s.messages)
    for x in (s, ref):
        x.set(ACT_IN, [3.0])
        for k in range(6):
            x.fmu.doStep(t + k * TS / 2, TS / 2)
    assert s.get(ACT_OUT) == ref.get(ACT_OUT)
    assert s.get(ACT_OUT) != y


# -- state --------------------------------------------------------------------------------------


def test_state_save_restore_and_serialize(fmus: dict, slave_factory: Any) -> None:
    model = fmus["actuator"]["model"]
    U = _inputs(model, 200, seed=10)
    a = slave_factory(fmus["actuator"]["fmu"], "a")
    _run_fmpy(a, model, U[:100])
    state = a.fmu.getFMUstate()
    blob = a.fmu.serializeFMUstate(state)

    def cont(s: Slave) -> np.ndarray:
        out = []
        for k in range(99, 199):  # the state was saved at t = 99 Ts
            s.set(ACT_IN, U[k])
            s.fmu.doStep(k * TS, TS)
            out.append(s.get(ACT_OUT))
        return np.asarray(out)

    first = cont(a)
    a.fmu.setFMUstate(state)
    again = cont(a)
    np.testing.assert_array_equal(first, again)  # bit-identical
    a.fmu.freeFMUstate(state)
    b = slave_factory(fmus["actuator"]["fmu"], "b")
    st_b = b.fmu.deSerializeFMUstate(blob)
    b.fmu.setFMUstate(st_b)
    b.fmu.freeFMUstate(st_b)
    np.testing.assert_array_equal(cont(b), first)
    assert json.loads(blob.partition(b"\n")[2])["k"] == 99
    # one digit of the model state changed: refused (checksum), logged, nothing restored
    digest, _, payload = blob.partition(b"\n")
    at = payload.index(b'"model"') + 40
    while not payload[at:at + 1].isdigit():
        at += 1
    digit = b"7" if payload[at:at + 1] != b"7" else b"3"
    damaged = digest + b"\n" + payload[:at] + digit + payload[at + 1:]
    c = slave_factory(fmus["actuator"]["fmu"], "c")
    before = c.get(ACT_OUT)
    st_c = c.fmu.deSerializeFMUstate(damaged)
    c.fmu.setFMUstate(st_c)
    c.fmu.freeFMUstate(st_c)
    assert c.get(ACT_OUT) == before
    assert any(st == 3 and "SHA-256 does not match" in m for st, m in c.messages)


@pytest.mark.parametrize("change", ["nan output", "negative clock", "infinite start"])
def test_a_state_with_a_valid_checksum_but_unusable_content_is_refused(
        fmus: dict, slave_factory: Any, change: str) -> None:
    # A state whose SHA-256 matches its JSON was restored whatever it held: a NaN output was
    # then answered with fmi2OK, and k = -5 made the next step advance 15 samples.
    model = fmus["actuator"]["model"]
    U = _inputs(model, 20, seed=3)
    a = slave_factory(fmus["actuator"]["fmu"], "a")
    _run_fmpy(a, model, U)
    doc = json.loads(a.fmu.serializeFMUstate(a.fmu.getFMUstate()).partition(b"\n")[2])
    if change == "nan output":
        doc["values"][a.vr[ACT_OUT[0]]] = math.nan
    elif change == "negative clock":
        doc["k"] = -5
    else:
        doc["t0"] = math.inf
    payload = json.dumps(doc, separators=(",", ":")).encode()
    blob = hashlib.sha256(payload).hexdigest().encode() + b"\n" + payload
    b = slave_factory(fmus["actuator"]["fmu"], "b")
    b.set(ACT_IN, U[0])
    b.fmu.doStep(0.0, TS)
    before = b.get(ACT_OUT)
    st = b.fmu.deSerializeFMUstate(blob)
    b.fmu.setFMUstate(st)
    b.fmu.freeFMUstate(st)
    assert b.get(ACT_OUT) == before
    assert any(s == 3 and "not restored" in m for s, m in b.messages), b.messages
    b.fmu.doStep(TS, TS)  # the clock is the instance's own: the step continues from TS


_PERCENT_HOST = r"""
import ctypes, hashlib, json, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.logging import addLoggerProxy

md = read_model_description(sys.argv[1])
vr = {v.name: v.valueReference for v in md.modelVariables}
logged = []
def logger(env, inst, status, category, msg):
    logged.append((status, msg.decode()))
cb = fmi2CallbackFunctions()
cb.logger = fmi2CallbackLoggerTYPE(logger)
addLoggerProxy(ctypes.byref(cb))  # formats the message as a printf format, as C hosts do
s = FMU2Slave(guid=md.guid, unzipDirectory=extract(sys.argv[1]),
              modelIdentifier=md.coSimulation.modelIdentifier, instanceName="pct")
s.instantiate(callbacks=cb, loggingOn=True)
s.setupExperiment(startTime=0.0)
s.enterInitializationMode()
s.exitInitializationMode()
s.setReal([vr[sys.argv[2]]], [1.0])
s.doStep(0.0, 1e-3)
doc = json.loads(s.serializeFMUstate(s.getFMUstate()).partition(b"\n")[2])
doc["values"][vr[sys.argv[2]]] = sys.argv[3]
payload = json.dumps(doc, separators=(",", ":")).encode()
st = s.deSerializeFMUstate(hashlib.sha256(payload).hexdigest().encode() + b"\n" + payload)
s.setFMUstate(st)
print(json.dumps(logged))
"""


def test_a_percent_sign_in_a_message_reaches_the_host_escaped(fmus: dict) -> None:
    # The binary hands the slave's message to the host's logger as its printf format with no
    # arguments, and fmpy's logger proxy (as a C host's logger) formats it.  A serialized state
    # with a valid checksum whose input value read "100%s%s..." was logged with the conversions
    # intact: the proxy read arguments never passed and the host died (SIGSEGV).
    import subprocess
    import sys

    value = "100%" + "%s" * 12 + "%n"
    out = subprocess.run([sys.executable, "-c", _PERCENT_HOST, str(fmus["actuator"]["fmu"]),
                          ACT_IN[0], value], capture_output=True, text=True, timeout=120,
                         check=False)
    assert out.returncode == 0, (out.returncode, out.stderr[-2000:])
    logged = json.loads(out.stdout.strip().splitlines()[-1])
    # formatted by the proxy, the message shows the value as it was
    assert any(s == 3 and repr(value) in m and "not restored" in m for s, m in logged), logged


def test_a_set_with_one_bad_reference_sets_nothing(fmus: dict, slave_factory: Any) -> None:
    # The README promises "nothing set"; the input of a mixed list was set.
    s = slave_factory(fmus["actuator"]["fmu"])
    before = s.get(ACT_IN + ACT_OUT)
    s.fmu.setReal([s.vr[ACT_IN[0]], s.vr[ACT_OUT[0]]], [7.0, 9.0])
    assert s.get(ACT_IN + ACT_OUT) == before
    assert any(st == 3 and "is an output" in m for st, m in s.messages)
    assert any(st == 3 and "nothing set" in m for st, m in s.messages)


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_non_finite_initial_output_is_refused(
        fmus: dict, slave_factory: Any, bad: float) -> None:
    # It was taken: getReal then answered NaN with fmi2OK until initialisation.
    name = f"{ACT_OUT[0]}_initial"
    s = slave_factory(fmus["actuator"]["fmu"], start=False)
    y0 = s.fmu.getReal([s.vr[name]])
    s.fmu.setupExperiment(startTime=0.0)
    s.fmu.enterInitializationMode()
    s.fmu.setReal([s.vr[name], s.vr[f"{ACT_OUT[1]}_initial"]], [bad, 1.0])
    assert s.fmu.getReal([s.vr[name]]) == y0
    assert all(math.isfinite(v) for v in s.get(ACT_OUT))
    assert any(st == 3 and name in m and "not finite" in m for st, m in s.messages)
    s.fmu.exitInitializationMode()
    assert s.get(ACT_OUT) == [float(v) for v in fmus["actuator"]["model"].initial_outputs]


def test_a_stop_time_before_the_start_time_is_refused(
        fmus: dict, slave_factory: Any) -> None:
    s = slave_factory(fmus["actuator"]["fmu"], start=False)
    s.fmu.setupExperiment(startTime=5.0, stopTime=1.0)
    assert any(st == 3 and "stop time 1.0 before start time 5.0" in m for st, m in s.messages)
    s.start(0.0)  # ignored: the instance is still in its first state
    s.fmu.doStep(0.0, TS)


# -- robustness ---------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_input_discards_and_names_variable(
    fmus: dict, slave_factory: Any, bad: float
) -> None:
    s = slave_factory(fmus["paper"]["fmu"])
    s.set(PAPER_IN, [1.0, 1.0])
    s.fmu.doStep(0.0, TS)
    before = s.get(PAPER_OUT)
    s.set(PAPER_IN, [1.0, bad])
    with pytest.raises(FMICallException) as info:
        s.fmu.doStep(TS, TS)
    assert "status 2" in str(info.value)  # fmi2Discard, not fatal
    assert any(st == 2 and "mc_pressure" in m for st, m in s.messages)  # as it answers
    assert s.get(PAPER_OUT) == before and all(math.isfinite(v) for v in before)
    # what a master asks after a Discard (FMI 2.0.5, 4.2.3); pythonfmu answers it itself
    from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated

    assert s.fmu.getBooleanStatus(fmi2Terminated) is True
    assert s.fmu.getRealStatus(fmi2LastSuccessfulTime) == TS
    s.set(PAPER_IN, [1.0, 1.0])
    s.fmu.doStep(TS, TS)  # usable again


def test_simulate_fmu_keeps_the_run_up_to_a_nan_input(fmus: dict) -> None:
    u = np.zeros(301, dtype=[("time", float)] + [(n, float) for n in PAPER_IN])
    u["time"] = np.arange(301) * TS
    u[PAPER_IN[0]], u[PAPER_IN[1]] = 1.0, 1.0
    u[PAPER_IN[1]][100:] = math.nan
    res = simulate_fmu(str(fmus["paper"]["fmu"]), stop_time=0.3, output_interval=TS, input=u,
                       output=list(PAPER_OUT))
    assert res["time"][-1] == pytest.approx(100 * TS)
    assert all(np.all(np.isfinite(res[name])) for name in PAPER_OUT)


def test_reset_gives_fresh_instance(fmus: dict, slave_factory: Any) -> None:
    model = fmus["actuator"]["model"]
    U = _inputs(model, 100, seed=11)
    s = slave_factory(fmus["actuator"]["fmu"])
    Y1 = _run_fmpy(s, model, U)
    s.fmu.reset()
    s.start()
    assert s.get(ACT_OUT) == list(model.initial_outputs)
    np.testing.assert_array_equal(_run_fmpy(s, model, U), Y1)


def test_instances_and_fmus_side_by_side(fmus: dict, slave_factory: Any) -> None:
    pm, am = fmus["paper"]["model"], fmus["actuator"]["model"]
    Up, Ua1, Ua2 = _inputs(pm, 150, 12), _inputs(am, 150, 13), _inputs(am, 150, 14)
    p = slave_factory(fmus["paper"]["fmu"], "p")
    a1 = slave_factory(fmus["actuator"]["fmu"], "a1")
    a2 = slave_factory(fmus["actuator"]["fmu"], "a2")
    Y = {id(x): [x.get(x_out)] for x, x_out in ((p, PAPER_OUT), (a1, ACT_OUT), (a2, ACT_OUT))}
    for k in range(1, 150):  # interleaved stepping
        for x, U, ins, outs in ((p, Up, PAPER_IN, PAPER_OUT), (a1, Ua1, ACT_IN, ACT_OUT),
                                (a2, Ua2, ACT_IN, ACT_OUT)):
            x.set(ins, U[k - 1])
            x.fmu.doStep((k - 1) * TS, TS)
            Y[id(x)].append(x.get(outs))
    _close(np.asarray(Y[id(p)]), narx.simulate(pm, Up)[0])
    _close(np.asarray(Y[id(a1)]), narx.simulate(am, Ua1)[0])
    _close(np.asarray(Y[id(a2)]), narx.simulate(am, Ua2)[0])


def _rss_kb() -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def test_instantiate_free_cycles_do_not_grow_memory(fmus: dict) -> None:
    import sys

    def cycle() -> None:
        s = Slave(fmus["paper"]["fmu"], "cyc")
        s.set(PAPER_IN, [1.0, 1.0])
        s.fmu.doStep(0.0, TS)
        s.close()

    for _ in range(10):
        cycle()
    gc.collect()
    rss0, path0 = _rss_kb(), len(sys.path)
    for _ in range(100):
        cycle()
    gc.collect()
    growth_kb = _rss_kb() - rss0
    assert growth_kb < 2048, f"RSS grew by {growth_kb} kB over 100 cycles"
    assert len(sys.path) <= path0 + 1


# -- physics plant FMU --------------------------------------------------------------------------


_BLOCKED_HOST = """
import sys
import numpy as np
from importlib.abc import MetaPathFinder

class _NoPackage(MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "ebs_surrogate" or name.startswith("ebs_surrogate."):
            raise ImportError(f"{name} is blocked: the FMU must carry its own code")
        return None

if sys.argv[2] == "block":
    sys.meta_path.insert(0, _NoPackage())
from fmpy import simulate_fmu

u = np.array([(0.0, 0.0), (0.02, 8.0), (0.1, 8.0)], dtype=[("time", float), ("plunger_cmd", float)])
r = simulate_fmu(sys.argv[1], stop_time=0.1, step_size=1e-3, output_interval=1e-3, input=u,
                 output=["actuator_pressure"])
print(repr(float(r["actuator_pressure"][40])))
"""


@pytest.mark.parametrize("custom", [False, True])
def test_physics_fmu_carries_the_plant(tmp_path: Path, custom: bool) -> None:
    # In a process where `import ebs_surrogate` fails, the physics FMU still runs (its plant
    # code ships in resources/), also with parameters of the shipped PlantParams class.
    import dataclasses
    import subprocess
    import sys

    from ebs_surrogate.fmu.export import export_physics_fmu
    from ebs_surrogate.plant import PlantParams

    params = dataclasses.replace(PlantParams(), i_max_A=50.0) if custom else None
    fmu = export_physics_fmu(tmp_path / "p.fmu", params=params, validate=False)
    finals = []
    for mode in ("block", "allow"):
        out = subprocess.run([sys.executable, "-c", _BLOCKED_HOST, str(fmu), mode],
                             capture_output=True, text=True, timeout=120, check=False)
        assert out.returncode == 0, out.stderr[-2000:]
        finals.append(float(out.stdout.strip().splitlines()[-1]))
    assert finals[0] == finals[1] > 1.0  # same plant with or without the package
    # and the parameters reached the shipped plant: 20 ms into the apply the weak motor lags
    assert (finals[0] < _default_final(tmp_path, _BLOCKED_HOST)) == custom


def test_python_host_releases_the_pythonfmu_state_before_exit(
    fmus: dict[str, Any], slave_factory: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # pythonfmu 0.7.0 releases its interpreter state twice at exit; in a Python host the slave
    # registers the binary's own release to run first (fmu/slaves/exit_release.py).
    from ebs_surrogate.fmu.slaves import exit_release

    s = slave_factory(fmus["actuator"]["fmu"])  # the FMU library is loaded in this process now
    unzipped = Path(Slave._unzipped[fmus["actuator"]["fmu"]])
    lib = next((unzipped / "binaries" / "linux64").glob("*.so")).resolve()
    assert s.fmu.component is not None
    assert exit_release.release_at_exit(unzipped / "resources") == [str(lib)]
    assert exit_release.release_at_exit(unzipped / "resources") == [str(lib)]  # once only
    # A library this process has not loaded is not touched, and a C host registers nothing.
    other = tmp_path / "binaries" / "linux64"
    other.mkdir(parents=True)
    (other / "x.so").write_bytes((unzipped / "binaries" / "linux64" / lib.name).read_bytes())
    assert exit_release.release_at_exit(tmp_path / "resources") == []
    monkeypatch.setattr(exit_release.sys, "orig_argv", [])
    assert exit_release.release_at_exit(unzipped / "resources") == []


@pytest.mark.slow
def test_python_host_exit_has_no_double_release(physics_fmu: Path) -> None:
    # Without the early release valgrind reports an invalid read in pythonfmu's
    # finalizePythonInterpreter at exit (a block the static destructors freed before), which
    # glibc turns into an abort ("corrupted double-linked list") when the heap lies unluckily.
    import shutil
    import subprocess
    import sys

    valgrind = shutil.which("valgrind")
    if valgrind is None:
        pytest.skip("valgrind is not installed")
    out = subprocess.run([valgrind, "--num-callers=12", sys.executable, "-c", _BLOCKED_HOST,
                          str(physics_fmu), "allow"],
                         capture_output=True, text=True, timeout=600, check=False,
                         env={**__import__("os").environ, "PYTHONMALLOC": "malloc"})
    assert out.returncode == 0, out.stderr[-2000:]
    assert float(out.stdout.strip().splitlines()[-1]) > 1.0
    assert "finalizePythonInterpreter" not in out.stderr


def _default_final(tmp_path: Path, script: str) -> float:
    import subprocess
    import sys

    from ebs_surrogate.fmu.export import export_physics_fmu

    fmu = tmp_path / "default.fmu"
    if not fmu.exists():
        export_physics_fmu(fmu, validate=False)
    out = subprocess.run([sys.executable, "-c", script, str(fmu), "block"], capture_output=True,
                         text=True, timeout=120, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def test_physics_fmu_validates_and_matches_plant(physics_fmu: Path, slave_factory: Any) -> None:
    from ebs_surrogate.plant import ActuatorPlant

    assert validate_fmu(str(physics_fmu)) == []
    md = read_model_description(str(physics_fmu))
    vars_ = {v.name: v for v in md.modelVariables}
    assert vars_["plunger_cmd"].unit == "mm" and vars_["actuator_pressure"].unit == "bar"
    assert vars_["actuator_volume"].unit == "cm3"
    plant = ActuatorPlant()
    plant.reset()
    s = slave_factory(physics_fmu)
    cmd = np.concatenate([np.linspace(0, 8, 100), np.full(100, 8.0), np.linspace(8, 0, 100)])
    for k, c in enumerate(cmd):
        plant.step(float(c), sample_time=TS)
        s.set(("plunger_cmd",), [c])
        s.fmu.doStep(k * TS, TS)
        ref = plant.outputs()
        got = s.get(("actuator_pressure", "actuator_volume"))
        assert got == [float(ref["actuator_pressure"]), float(ref["actuator_volume"])]
    state = s.fmu.getFMUstate()
    s.fmu.doStep(len(cmd) * TS, 10 * TS)
    after = s.get(("actuator_pressure",))
    s.fmu.setFMUstate(state)
    s.fmu.doStep(len(cmd) * TS, 10 * TS)
    assert s.get(("actuator_pressure",)) == after
    s.fmu.freeFMUstate(state)
