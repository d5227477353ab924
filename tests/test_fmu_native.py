"""Tests of the native (C) FMU: fmu_native, native_codegen, native_build and ebs_surrogate/native.

The binaries are cross-compiled with zig (the ``native`` extra, also in ``test``).  Without
ziglang only the host-compiler fallback is tested and the cross-platform checks skip, saying why.
The fast tests use the seeded random models of ``test_fmu`` (plus one with a combined regressor
term); the ``slow`` tests train the paper and actuator presets and run val1-3.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import zipfile
from importlib.util import find_spec
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated
from fmpy.validation import validate_fmu

from ebs_surrogate.cli import main
from ebs_surrogate.errors import FmuError
from ebs_surrogate.fmu.export import export_model_fmu
from ebs_surrogate.fmu.native_build import universal_macho
from ebs_surrogate.fmu.native_codegen import c_double
from ebs_surrogate.fmu.native_export import export_native_fmu
from ebs_surrogate.identification.modelfile import load_model, save_model
from ebs_surrogate.runtime import canfis, narx
from tests.models import ACT_IN, ACT_OUT, PAPER_OUT, TS, actuator_model, paper_model, random_model
from tests.test_fmu import Slave, _inputs

# Every test here builds (cross-compiles) or runs native FMUs.
pytestmark = pytest.mark.slow

HAVE_ZIG = find_spec("ziglang") is not None
needs_zig = pytest.mark.skipif(not HAVE_ZIG, reason="ziglang not installed (pip install "
                               "'ebs-surrogate[native]'): no cross-compiled binaries")
FMI2_ERROR, FMI2_DISCARD = 3, 2
FMI2_FUNCTIONS = (
    "fmi2GetTypesPlatform fmi2GetVersion fmi2SetDebugLogging fmi2Instantiate fmi2FreeInstance "
    "fmi2SetupExperiment fmi2EnterInitializationMode fmi2ExitInitializationMode fmi2Terminate "
    "fmi2Reset fmi2GetReal fmi2GetInteger fmi2GetBoolean fmi2GetString fmi2SetReal "
    "fmi2SetInteger fmi2SetBoolean fmi2SetString fmi2GetFMUstate fmi2SetFMUstate "
    "fmi2FreeFMUstate fmi2SerializedFMUstateSize fmi2SerializeFMUstate fmi2DeSerializeFMUstate "
    "fmi2GetDirectionalDerivative fmi2EnterEventMode fmi2NewDiscreteStates "
    "fmi2EnterContinuousTimeMode fmi2CompletedIntegratorStep fmi2SetTime "
    "fmi2SetContinuousStates fmi2GetDerivatives fmi2GetEventIndicators fmi2GetContinuousStates "
    "fmi2GetNominalsOfContinuousStates fmi2SetRealInputDerivatives "
    "fmi2GetRealOutputDerivatives fmi2DoStep fmi2CancelStep fmi2GetStatus fmi2GetRealStatus "
    "fmi2GetIntegerStatus fmi2GetBooleanStatus fmi2GetStringStatus"
).split()


def servo_model() -> narx.NarxModel:
    """The actuator preset's shape: a combined servo-error term ``cmd(k-l) - vol(k-l)/a``."""
    model = random_model(
        "servo", (3, 1, 2), ACT_IN, ACT_OUT,
        [("plunger_cmd", 1), ("plunger_cmd", 2), ("actuator_volume", 1)],
        seed=3, lo=[-2.0, -2.0, -1.0], hi=[10.0, 10.0, 1.0],
    )
    terms = (narx.Term("plunger_cmd", 1, (("actuator_volume", 1, -0.8),)),
             narx.Term("plunger_cmd", 2, (("actuator_volume", 2, -0.8),)),
             narx.Term("actuator_volume", 1))
    st = narx.NarxStructure(ACT_IN, ACT_OUT, terms)
    # An ARX baseline, so that the guard's hand-over of the fed-back outputs to it is run too.
    arx = canfis.CanfisParams((1, 1, 1), (np.zeros(1),) * 3, (np.zeros(1),) * 3,
                              np.random.default_rng(8).normal(scale=0.3, size=(1, 4, 2)))
    return narx.NarxModel("servo", st, model.params, TS, model.lower, model.upper,
                          model.initial_outputs, units=model.units,
                          output_lower=np.array([-1.0, -1.0]), output_upper=np.array([1.0, 1.0]),
                          arx=arx,
                          # Limits on the pressure (not fed back) and on the volume (fed
                          # back: the held value enters the recursion) in both runtimes.
                          output_limits=(np.array([-0.05, -0.4]), np.array([0.05, np.inf])))


@pytest.fixture(scope="session")
def native(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Model files, native FMUs and (for the description check) pythonfmu FMUs."""
    root = tmp_path_factory.mktemp("native")
    out: dict[str, Any] = {}
    for key, model in (("paper", paper_model()), ("actuator", actuator_model()),
                       ("servo", servo_model())):
        path = save_model(model, root / f"{key}.json")
        out[key] = {"model": load_model(path), "json": path,
                    "fmu": export_native_fmu(path, root / f"{key}_native.fmu")}
    return out


@pytest.fixture()
def slave(native: dict) -> Any:
    made: list[Slave] = []

    def make(key: str, name: str = "inst", **kw: Any) -> Slave:
        s = Slave(native[key]["fmu"], name, **kw)
        made.append(s)
        return s

    yield make
    for s in made:
        try:
            s.close()
        except FMICallException:  # a test may leave the instance terminated
            s.fmu.freeInstance()


def _status(call: Any, *args: Any) -> int:
    """Status of an fmpy call (0 when it returned normally)."""
    try:
        call(*args)
    except FMICallException as exc:
        return int(exc.status)
    return 0


def _run(s: Slave, model: narx.NarxModel, U: np.ndarray, *, accumulate: bool = False,
         ext: np.ndarray | None = None, t0: float = 0.0) -> np.ndarray:
    st = model.structure
    Y = np.empty((len(U), len(st.outputs)))
    Y[0] = s.get(st.outputs)
    t = t0
    for k in range(1, len(U)):
        s.set(st.inputs, U[k - 1])
        s.fmu.doStep(t if accumulate else t0 + (k - 1) * TS, TS)
        t += TS
        Y[k] = s.get(st.outputs)
        if ext is not None:
            ext[k] = s.extrapolating()
    return Y


def _assert_close_to_range(Y: np.ndarray, Y_ref: np.ndarray, tol: float = 1e-12) -> None:
    span = np.ptp(Y_ref, axis=0)
    err = np.max(np.abs(Y - Y_ref), axis=0) / np.where(span > 0, span, 1.0)
    assert np.all(err <= tol), f"max error relative to range {err}"


# -- build, description, binaries -------------------------------------------------------------


@pytest.mark.parametrize("key", ["paper", "actuator", "servo"])
def test_native_fmu_validates_and_lists_sources(native: dict, key: str) -> None:
    fmu = native[key]["fmu"]
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    assert md.coSimulation.needsExecutionTool is False
    files = md.buildConfigurations[0].sourceFileSets[0].sourceFiles
    assert files == ["ebs_model.c", "ebs_freerun.c", "ebs_fmi2.c"]
    with zipfile.ZipFile(fmu) as zf:
        names = set(zf.namelist())
    assert {f"sources/{n}" for n in files} <= names
    assert "sources/fmi2Functions.h" in names and "sources/README.txt" in names
    platforms = {n.split("/")[1] for n in names if n.startswith("binaries/")}
    assert platforms == ({"linux64", "win64", "darwin64"} if HAVE_ZIG else {"linux64"})


def _description(fmu: Path) -> tuple[Any, ...]:
    md = read_model_description(str(fmu))
    cs = md.coSimulation
    variables = [
        (v.name, v.valueReference, v.type, v.causality, v.variability, v.initial,
         v.description, v.start, v.declaredType, getattr(v, "unit", None))
        for v in md.modelVariables
    ]
    units = [(u.name, str(u.baseUnit)) for u in md.unitDefinitions]
    structure = (
        [(u.variable.name, [d.name for d in u.dependencies]) for u in md.outputs],
        [(u.variable.name, [d.name for d in u.dependencies]) for u in md.initialUnknowns],
    )
    flags = (cs.modelIdentifier, cs.canHandleVariableCommunicationStepSize,
             cs.canGetAndSetFMUstate, cs.canSerializeFMUstate, cs.canInterpolateInputs,
             cs.canBeInstantiatedOnlyOncePerProcess)
    exp = (md.defaultExperiment.startTime, md.defaultExperiment.stepSize)
    # The raw attributes too: fmpy reads "0" and "0.0" alike, a host may not.
    variables_xml = ET.fromstring(zipfile.ZipFile(fmu).read("modelDescription.xml")).find(
        "ModelVariables")
    assert variables_xml is not None
    raw = [sorted(sv.attrib.items()) + [sorted(c.attrib.items()) for c in sv]
           for sv in variables_xml]
    return (md.modelName, md.description, variables, units, structure, flags, exp, raw)


@pytest.mark.slow
@pytest.mark.parametrize("key", ["paper", "servo"])
def test_same_model_description_as_pythonfmu(native: dict, key: str, tmp_path: Path) -> None:
    py = export_model_fmu(native[key]["json"], tmp_path / "py.fmu")
    assert _description(native[key]["fmu"]) == _description(py)


@needs_zig
def test_linux_binary_needs_only_libc_and_libm(native: dict, tmp_path: Path) -> None:
    import lief

    with zipfile.ZipFile(native["actuator"]["fmu"]) as zf:
        data = zf.read("binaries/linux64/actuator.so")
    elf = lief.ELF.parse(list(data))
    needed = {lib for lib in elf.libraries}
    assert needed <= {"libc.so.6", "libm.so.6"} and "libc.so.6" in needed
    exported = {s.name for s in elf.exported_functions}
    assert set(FMI2_FUNCTIONS) <= exported
    assert not [n for n in exported if n.startswith("ebs_")]  # nothing else leaks
    # glibc symbol versions no newer than 2.17 (the target): loads on old distributions
    versions = {aux.name for req in elf.symbols_version_requirement
                for aux in req.get_auxiliary_symbols()}
    assert versions and all(tuple(map(int, v.split("_")[1].split("."))) <= (2, 17)
                            for v in versions if v.startswith("GLIBC_"))


@needs_zig
def test_windows_and_macos_binaries_export_every_fmi2_function(native: dict) -> None:
    import lief

    with zipfile.ZipFile(native["paper"]["fmu"]) as zf:
        dll = zf.read("binaries/win64/paper_n_4.dll")
        dylib = zf.read("binaries/darwin64/paper_n_4.dylib")
    pe = lief.PE.parse(list(dll))
    assert pe.header.machine == lief.PE.Header.MACHINE_TYPES.AMD64
    assert pe.optional_header.magic == lief.PE.PE_TYPE.PE32_PLUS
    assert pe.header.has_characteristic(lief.PE.Header.CHARACTERISTICS.DLL)
    assert set(FMI2_FUNCTIONS) <= {e.name for e in pe.get_export().entries}
    system = {"kernel32.dll", "msvcrt.dll", "ucrtbase.dll", "ntdll.dll"}
    imports = [imp.name.lower() for imp in pe.imports]
    assert all(n in system or n.startswith("api-ms-win-crt-") for n in imports), imports
    fat = lief.MachO.parse(list(dylib))
    cpus = {fat.at(i).header.cpu_type for i in range(fat.size)}
    assert cpus == {lief.MachO.Header.CPU_TYPE.X86_64, lief.MachO.Header.CPU_TYPE.ARM64}
    for i in range(fat.size):
        macho = fat.at(i)
        assert macho.header.file_type == lief.MachO.Header.FILE_TYPE.DYLIB
        names = {s.name.removeprefix("_") for s in macho.exported_symbols}
        assert set(FMI2_FUNCTIONS) <= names
        own = "@rpath/paper_n_4.dylib"  # LC_ID_DYLIB: the library's own install name
        assert {lib.name for lib in macho.libraries} - {own} == {"/usr/lib/libSystem.B.dylib"}


def test_universal_macho_rejects_other_files() -> None:
    with pytest.raises(FmuError, match="Mach-O"):
        universal_macho([b"\x7fELF" + b"\0" * 60])


def test_export_is_reproducible(native: dict, tmp_path: Path) -> None:
    again = export_native_fmu(native["servo"]["json"], tmp_path / "again.fmu")
    assert again.read_bytes() == native["servo"]["fmu"].read_bytes()


def test_c_double_round_trips() -> None:
    for v in (0.1, -1e-300, 5e-324, 1.7976931348623157e308, 1 / 3, -0.0):
        assert float(c_double(v).strip("()")) == v
    assert c_double(math.inf) == "INFINITY"
    with pytest.raises(ValueError, match="NaN"):
        c_double(math.nan)


def test_host_compiler_fallback_names_what_is_missing(native: dict, tmp_path: Path) -> None:
    notes: list[str] = []
    fmu = export_native_fmu(native["paper"]["json"], tmp_path / "host.fmu", use_zig=False,
                            progress=notes.append)
    assert validate_fmu(str(fmu)) == []
    assert any("ziglang" in n and "win64" in n and "darwin64" in n for n in notes)
    with zipfile.ZipFile(fmu) as zf:
        assert [n for n in zf.namelist() if n.startswith("binaries/")] == [
            "binaries/linux64/paper_n_4.so"]


def test_cli_export_native_and_bad_runtime(native: dict, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli.fmu"
    assert main(["export", str(native["servo"]["json"]), "--runtime", "native",
                 "--out", str(out)]) == 0
    assert "native runtime" in capsys.readouterr().out
    assert out.read_bytes() == native["servo"]["fmu"].read_bytes()
    with pytest.raises(SystemExit) as info:
        main(["export", str(native["servo"]["json"]), "--runtime", "java", "--out", str(out)])
    assert info.value.code == 2
    assert main(["export", str(tmp_path / "missing.json"), "--runtime", "native",
                 "--out", str(tmp_path / "m.fmu")]) == 2
    assert not (tmp_path / "m.fmu").exists()


# -- numbers: the same free run as narx.simulate ----------------------------------------------


@pytest.mark.parametrize("key", ["paper", "actuator", "servo"])
@pytest.mark.parametrize("clamp", [False, True])
def test_fmpy_stepping_equals_python_free_run(native: dict, slave: Any, key: str,
                                              clamp: bool) -> None:
    model = native[key]["model"]
    U = _inputs(model, 600, seed=4, spread=2.5)  # beyond the range: the guard acts
    Y_ref, flags = narx.simulate(model, U, clamp=clamp)
    s = slave(key, start=False)
    s.start(clamp_inputs=clamp)
    ext = np.zeros(len(U), dtype=bool)
    Y = _run(s, model, U, ext=ext)
    _assert_close_to_range(Y, Y_ref)
    np.testing.assert_array_equal(ext, flags)
    assert flags.any()
    if model.output_limits is not None:  # the limits held the outputs on the way
        lo, hi = model.output_limits
        for j in np.flatnonzero(np.isfinite(lo) | np.isfinite(hi)):
            assert np.any((Y_ref[1:, j] == lo[j]) | (Y_ref[1:, j] == hi[j])), j
    if key == "servo":  # its ARX (built for this) took the fed-back outputs over on the way
        no_arx = dataclasses.replace(model, arx=None)
        assert not np.allclose(narx.simulate(no_arx, U, clamp=clamp)[0], Y_ref)
    warnings = [m for st, m in s.messages if st == 1 and "training range" in m]
    assert len(warnings) == int(np.sum(flags[1:] & ~flags[:-1]))


@pytest.mark.parametrize("runtime", ["native", "pythonfmu"])
def test_the_excursion_warning_names_each_input_once(tmp_path: Path, runtime: str) -> None:
    """Three lags of one input, each with its own training range: an input beyond all three is
    one excursion of that input, and the warning names it once."""
    from ebs_surrogate.fmu.export import export_model_fmu
    from tests.models import random_model

    model = random_model("lags", (2, 1, 1, 1), ("u",), ("y",),
                         [("u", 1), ("u", 2), ("u", 3), ("y", 1)], seed=5,
                         lo=[0.0, 0.1, 0.2, -1.0], hi=[1.0, 1.1, 1.2, 1.0])
    path = save_model(model, tmp_path / "lags.json")
    s = Slave(export_model_fmu(path, tmp_path / "lags.fmu", runtime=runtime), "w")
    try:
        for k in range(5):
            s.set(("u",), [5.0])
            s.fmu.doStep(k * TS, TS)
        warnings = [m for st, m in s.messages if st == 1 and "training range" in m]
    finally:
        s.close()
    assert warnings and all(m.count("u=5 ") == 1 for m in warnings), warnings


def test_initial_outputs_and_reset(native: dict, slave: Any) -> None:
    model = native["actuator"]["model"]
    y0 = [1.25, -0.5]
    s = slave("actuator", start=False)
    s.start(**{f"{n}_initial": v for n, v in zip(ACT_OUT, y0, strict=True)})
    assert s.get(ACT_OUT) == y0
    U = _inputs(model, 80, seed=5)
    _assert_close_to_range(_run(s, model, U), narx.simulate(model, U, y0=y0)[0])
    s.fmu.reset()
    s.start()
    _assert_close_to_range(_run(s, model, U), narx.simulate(model, U)[0])


def test_accumulated_time_equals_integer_steps_bit_for_bit(native: dict, slave: Any) -> None:
    """60 s at 1 kHz, the host summing ``t += h`` versus ``t = k h``."""
    model = native["actuator"]["model"]
    U = _inputs(model, 60_001, seed=7)
    a = _run(slave("actuator", "a"), model, U, accumulate=True)
    b = _run(slave("actuator", "b"), model, U)
    np.testing.assert_array_equal(a, b)
    _assert_close_to_range(a, narx.simulate(model, U)[0])


@pytest.mark.parametrize("t0", [2e5, -2e5])
def test_accumulated_time_from_a_large_start_time(native: dict, slave: Any, t0: float) -> None:
    """From t0 = +-2e5 s a host summing ``t += h`` drifts by about 1e-6 samples within the
    first hundred steps; it must still reach the samples of ``t = t0 + k h``."""
    model = native["actuator"]["model"]
    U = _inputs(model, 3001, seed=9)
    a, b = slave("actuator", "a", start=False), slave("actuator", "b", start=False)
    a.start(start_time=t0)
    b.start(start_time=t0)
    Y = _run(a, model, U, accumulate=True, t0=t0)
    np.testing.assert_array_equal(Y, _run(b, model, U, t0=t0))
    _assert_close_to_range(Y, narx.simulate(model, U)[0])


@pytest.mark.parametrize("factor", [10, 0.5, 0.3])
def test_any_communication_step(native: dict, slave: Any, factor: float) -> None:
    """Steps of 10 Ts, Ts/2 and 0.3 Ts (accumulated) end on the samples of the free run whose
    input at each instant is the one the host set last at or before it (the sampled input)."""
    model = native["servo"]["model"]
    U = _inputs(model, 201, seed=8)  # constant over blocks of 10 samples
    s = slave("servo")
    t, k = 0.0, 0
    sets: list[tuple[float, np.ndarray]] = []  # (communication point, input set there)
    ends: list[tuple[int, list[float]]] = []
    while k < 190:
        s.set(ACT_IN, U[k])
        sets.append((t, U[k]))
        s.fmu.doStep(t, factor * TS)
        t += factor * TS
        k = math.floor(t / TS + 1e-6)
        ends.append((k, s.get(ACT_OUT)))
    sampled = np.array([next(u for tc, u in reversed(sets) if tc <= j * TS + 1e-9)
                        for j in range(k + 1)])
    Y_ref, _ = narx.simulate(model, sampled)
    if factor == 0.3:  # some instants fall inside a step: the late set is not yet in force
        assert not np.array_equal(sampled, U[:k + 1])
    for j, y in ends:
        np.testing.assert_allclose(y, Y_ref[j], rtol=1e-13, atol=1e-13)
    assert len(ends) >= 19


def test_an_input_set_between_two_instants_acts_from_the_next(native: dict, slave: Any
                                                               ) -> None:
    """A host at Ts/2 that sets the input at 10.5 Ts gets, at every instant, the outputs of a
    host at Ts that sets it at 11 Ts (the sampled plant's), not of one that sets it at 10 Ts."""
    def run(s: Any, h: float, t_switch: float) -> dict[int, list[float]]:
        out, t = {}, 0.0
        for _ in range(round(16 * TS / h)):
            s.set(ACT_IN, [5.0 if t >= t_switch - 1e-12 else 0.0])
            s.fmu.doStep(t, h)
            t += h
            if abs(t / TS - round(t / TS)) < 1e-6:
                out[round(t / TS)] = s.get(ACT_OUT)
        return out

    half = run(slave("actuator", "half"), TS / 2, 10.5 * TS)
    late = run(slave("actuator", "late"), TS, 11 * TS)
    early = run(slave("actuator", "early"), TS, 10 * TS)
    assert half.keys() == late.keys()
    for k in half:
        np.testing.assert_allclose(half[k], late[k], rtol=1e-13, atol=1e-13)
    assert half[12] != early[12]  # the input does act, one instant later


def test_libcosimpy_equals_python_free_run(native: dict) -> None:
    cosim = pytest.importorskip("libcosimpy.CosimExecution")
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    model = native["servo"]["model"]
    U = _inputs(model, 400, seed=6, spread=2.0)
    Y_ref, _ = narx.simulate(model, U)
    Y = _run_libcosim(cosim, CosimManipulator, CosimObserver, CosimLocalSlave,
                      native["servo"]["fmu"], model, U)
    _assert_close_to_range(Y[1:], Y_ref[1:])


def _run_libcosim(cosim: Any, manipulator: Any, observer: Any, local: Any, fmu: Path,
                  model: narx.NarxModel, U: np.ndarray) -> np.ndarray:
    st = model.structure
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    ex = cosim.CosimExecution.from_step_size(step_size=int(round(model.sample_time * 1e9)))
    idx = ex.add_local_slave(local(fmu_path=str(fmu), instance_name="plant"))
    obs, man = observer.create_last_value(), manipulator.create_override()
    ex.add_observer(obs)
    ex.add_manipulator(man)
    in_vrs, out_vrs = [vr[n] for n in st.inputs], [vr[n] for n in st.outputs]
    Y = np.full((len(U), len(st.outputs)), np.nan)
    for k in range(1, len(U)):
        man.slave_real_values(idx, in_vrs, [float(v) for v in U[k - 1]])
        assert ex.step()
        Y[k] = obs.last_real_values(idx, out_vrs)
    return Y


def test_runs_in_a_clean_process_without_preload(native: dict, tmp_path: Path) -> None:
    """No LD_PRELOAD, PYTHONPATH or PYTHONHOME: the binary needs no Python at all."""
    script = tmp_path / "run.py"
    script.write_text(
        "import sys\nfrom fmpy import simulate_fmu\n"
        "r = simulate_fmu(sys.argv[1], stop_time=0.05, output_interval=0.001)\n"
        "print(len(r), float(r['actuator_pressure'][-1]))\n", encoding="utf-8")
    env = {k: v for k, v in os.environ.items()
           if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME")}
    proc = subprocess.run([sys.executable, "-I", str(script), str(native["servo"]["fmu"])],
                          capture_output=True, text=True, env=env, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    n, last = proc.stdout.split()
    assert int(n) == 51 and math.isfinite(float(last))


# -- the FMU contract: illegal calls are fmi2Error and change nothing --------------------------


def test_illegal_calls_return_error(native: dict, slave: Any) -> None:
    s = slave("paper", start=False)
    vr, f = s.vr, s.fmu
    assert _status(f.doStep, 0.0, TS) == FMI2_ERROR  # before initialisation
    assert _status(f.exitInitializationMode) == FMI2_ERROR
    s.start()
    out = vr["actuator_volume"]
    y_before = f.getReal([out])
    for call, args in [
        (f.getReal, ([0xFFFFFFFF],)),
        (f.getReal, ([vr["extrapolating"]],)),
        (f.getBoolean, ([999],)),
        (f.getBoolean, ([vr["pedal_travel"]],)),
        (f.getInteger, ([0],)),
        (f.getString, ([0],)),
        (f.setReal, ([out], [1.0])),  # an output
        (f.setReal, ([vr["actuator_volume_initial"]], [1.0])),  # a parameter after init
        (f.setBoolean, ([vr["extrapolating"]], [True])),
        (f.setBoolean, ([vr["clamp_inputs"]], [True])),
        (f.setInteger, ([0], [1])),
        (f.setupExperiment, ()),
        (f.enterInitializationMode, ()),
        (f.doStep, (0.0, -TS)),  # negative step
        (f.doStep, (0.5, TS)),  # does not continue from the last step
        (f.doStep, (0.0, math.nan)),
        (f.doStep, (0.0, 1e7)),  # 1e10 samples: refused, not stepped through
        (f.doStep, (0.0, 1e300)),
    ]:
        assert _status(call, *args) == FMI2_ERROR, (call.__name__, args)
    assert f.getReal([out]) == y_before
    assert not f.getBoolean([vr["clamp_inputs"]])[0]
    assert sum(st == FMI2_ERROR for st, _ in s.messages) >= 18
    assert any("0xFFFFFFFF" in m or "4294967295" in m for _, m in s.messages)
    f.doStep(0.0, 100 * TS)  # still usable: 100 samples
    assert _status(f.doStep, 0.0, TS) == FMI2_ERROR  # backwards
    f.terminate()
    assert _status(f.doStep, 100 * TS, TS) == FMI2_ERROR  # after terminate
    assert _status(f.setReal, [vr["pedal_travel"]], [1.0]) == FMI2_ERROR
    assert _status(f.terminate) == FMI2_ERROR


def test_a_step_past_a_defined_stop_time_is_an_error(native: dict, slave: Any) -> None:
    """FMI 2.0.5, 2.1.6: computing past the stop time of fmi2SetupExperiment is fmi2Error;
    steps that end at it (within rounding) are legal, and fmi2Reset forgets it."""
    s = slave("servo", start=False)
    f = s.fmu
    f.setupExperiment(startTime=0.0, stopTime=0.005)
    f.enterInitializationMode()
    f.exitInitializationMode()
    t = 0.0
    for _ in range(5):  # accumulated time: 0.005 within rounding
        f.doStep(t, TS)
        t += TS
    assert _status(f.doStep, t, TS) == FMI2_ERROR
    assert any("past the stop time 0.0050000000000000001" in m for _, m in s.messages)
    f.reset()
    s.start()  # no stop time: the same step is legal
    f.doStep(0.0, 0.006)


def test_max_samples_per_step(native: dict, slave: Any) -> None:
    s = slave("paper")
    s.fmu.doStep(0.0, 100_000 * TS)  # the documented maximum
    assert _status(s.fmu.doStep, 100_000 * TS, 100_001 * TS) == FMI2_ERROR
    assert any("at most 100000" in m for _, m in s.messages)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_discards_and_keeps_state(native: dict, slave: Any, bad: float) -> None:
    s = slave("servo")
    s.set(ACT_IN, [1.0])
    s.fmu.doStep(0.0, TS)
    before = s.get(ACT_OUT)
    s.set(ACT_IN, [bad])
    assert _status(s.fmu.doStep, TS, TS) == FMI2_DISCARD
    assert any("plunger_cmd" in m for _, m in s.messages)
    assert s.get(ACT_OUT) == before
    # what a master asks after a Discard (FMI 2.0.5, 4.2.3), answered as the pythonfmu FMU does
    assert s.fmu.getBooleanStatus(fmi2Terminated) is True
    assert s.fmu.getRealStatus(fmi2LastSuccessfulTime) == TS
    s.set(ACT_IN, [1.0])
    s.fmu.doStep(TS, TS)
    assert all(math.isfinite(v) for v in s.get(ACT_OUT))
    assert s.fmu.getBooleanStatus(fmi2Terminated) is False


def test_a_non_finite_input_is_refused_before_it_is_latched_between_two_instants(
        native: dict, slave: Any) -> None:
    """NaN set at an instant: the half step, which would latch it for the sample under way, is
    discarded and changes nothing; with a finite input the instance goes on as one that never
    saw the NaN (latched, the NaN used to refuse every later step)."""
    # the second logger registered gets the messages (fmpy's proxy keeps one)
    ref, s = slave("actuator", "ref"), slave("actuator", "s")
    for x in (s, ref):
        x.set(ACT_IN, [1.0])
        x.fmu.doStep(0.0, 10 * TS)
    y = s.get(ACT_OUT)
    s.set(ACT_IN, [math.nan])
    assert _status(s.fmu.doStep, 10 * TS, TS / 2) == FMI2_DISCARD
    assert any("input `plunger_cmd` is nan" in m for _, m in s.messages)
    assert s.get(ACT_OUT) == y
    for x in (s, ref):
        x.set(ACT_IN, [3.0])
        for k in range(6):
            x.fmu.doStep(10 * TS + k * TS / 2, TS / 2)
    assert s.get(ACT_OUT) == ref.get(ACT_OUT)
    assert s.get(ACT_OUT) != y


def test_simulate_fmu_keeps_the_run_up_to_a_nan_input(native: dict) -> None:
    """fmpy's simulate_fmu asks fmi2Terminated after a Discard: the native FMU used to answer
    Discard there, and fmpy raised and lost the whole result."""
    from fmpy import simulate_fmu

    u = np.zeros(301, dtype=[("time", float), ("plunger_cmd", float)])
    u["time"] = np.arange(301) * TS
    u["plunger_cmd"] = 1.0
    u["plunger_cmd"][100:] = math.nan
    res = simulate_fmu(str(native["servo"]["fmu"]), stop_time=0.3, output_interval=TS,
                       input=u, output=list(ACT_OUT))
    assert res["time"][-1] == pytest.approx(100 * TS)
    assert all(np.all(np.isfinite(res[name])) for name in ACT_OUT)


def test_hostile_inputs_never_give_nan_with_ok(native: dict, slave: Any) -> None:
    for key in ("paper", "actuator", "servo"):
        s = slave(key)
        model = native[key]["model"]
        t = 0.0
        for v in (1e200, -1e200, 1e308, -50.0, 1e-300, 3.0):
            s.set(model.structure.inputs, [v] * len(model.structure.inputs))
            for _ in range(300):
                assert _status(s.fmu.doStep, t, TS) in (0, FMI2_DISCARD)
                t += TS
                assert all(math.isfinite(y) for y in s.get(model.structure.outputs))


def test_set_initial_to_non_finite_is_refused(native: dict, slave: Any) -> None:
    s = slave("paper", start=False)
    s.fmu.setupExperiment(startTime=0.0)
    s.fmu.enterInitializationMode()
    assert _status(s.fmu.setReal, [s.vr["actuator_volume_initial"]], [math.nan]) == FMI2_ERROR
    s.fmu.exitInitializationMode()
    assert all(math.isfinite(v) for v in s.get(PAPER_OUT))


def test_state_round_trip_serialize_and_foreign_states(native: dict, slave: Any) -> None:
    model = native["servo"]["model"]
    U = _inputs(model, 200, seed=10)
    a = slave("servo", "a")
    _run(a, model, U[:100])
    state = a.fmu.getFMUstate()
    blob = a.fmu.serializeFMUstate(state)

    def cont(s: Slave) -> np.ndarray:
        out = []
        for k in range(100, 200):
            s.set(ACT_IN, U[k])
            s.fmu.doStep((k - 1) * TS, TS)
            out.append(s.get(ACT_OUT))
        return np.asarray(out)

    first = cont(a)
    a.fmu.setFMUstate(state)
    np.testing.assert_array_equal(cont(a), first)
    b = slave("servo", "b")
    st_b = b.fmu.deSerializeFMUstate(blob)
    b.fmu.setFMUstate(st_b)
    b.fmu.freeFMUstate(st_b)
    np.testing.assert_array_equal(cont(b), first)
    # truncated, corrupted and foreign bytes, and another FMU's state, are refused
    c = slave("actuator", "c")
    for bad in (blob[:-1], blob[:10], bytes(len(blob)), blob[:40] + b"x" + blob[41:]):
        assert _status(a.fmu.deSerializeFMUstate, bad) == FMI2_ERROR
    assert _status(c.fmu.deSerializeFMUstate, blob) == FMI2_ERROR
    assert _status(c.fmu.setFMUstate, state) == FMI2_ERROR
    a.fmu.freeFMUstate(state)


def test_two_fmus_and_instances_interleaved(native: dict, slave: Any) -> None:
    models = {k: native[k]["model"] for k in ("actuator", "servo")}
    U = {k: _inputs(m, 300, seed=12) for k, m in models.items()}
    ref = {k: narx.simulate(m, U[k])[0] for k, m in models.items()}
    runs = [(k, slave(k, f"{k}{i}")) for k in models for i in range(2)]
    Y = {id(s): [s.get(models[k].structure.outputs)] for k, s in runs}
    for j in range(1, 300):
        for k, s in runs:
            s.set(ACT_IN, U[k][j - 1])
            s.fmu.doStep((j - 1) * TS, TS)
            Y[id(s)].append(s.get(models[k].structure.outputs))
    for k, s in runs:
        _assert_close_to_range(np.asarray(Y[id(s)]), ref[k])


# -- the trained presets over val1-3 (slow: training) ------------------------------------------


@pytest.fixture(scope="session")
def presets(trained_presets: dict[str, Path], tmp_path_factory: pytest.TempPathFactory
            ) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("native_presets")
    out = {}
    for preset, path in trained_presets.items():
        out[preset] = {"json": path, "model": load_model(path),
                       "fmu": export_native_fmu(path, root / f"{preset}.fmu")}
    return out


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["paper", "actuator"])
def test_trained_presets_equal_python_free_run_on_validation_data(
    presets: dict, reference_dir: Path, preset: str
) -> None:
    from ebs_surrogate.data import read_csv

    cosim = pytest.importorskip("libcosimpy.CosimExecution")
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    model, fmu = presets[preset]["model"], presets[preset]["fmu"]
    st = model.structure
    for name in ("val1", "val2", "val3"):
        ds = read_csv(reference_dir / f"{name}.csv")
        U = np.column_stack([ds.signals[n] for n in st.inputs])
        Y_ref, _ = narx.simulate(model, U)
        s = Slave(fmu, name)
        try:
            _assert_close_to_range(_run(s, model, U, accumulate=True), Y_ref)
        finally:
            s.close()
        Y = _run_libcosim(cosim, CosimManipulator, CosimObserver, CosimLocalSlave, fmu,
                          model, U)
        _assert_close_to_range(Y[1:], Y_ref[1:])
    meta = json.loads(presets[preset]["json"].read_text())
    assert meta["name"] == model.name
