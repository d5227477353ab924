"""The FMI contract of the project's FMUs, checked with the conformance suite and by hand.

A short seeded subset of :mod:`ebs_surrogate.fmu.conformance` runs here (the full run is
``benchmarks/bench_conformance.py`` or ``ebs-surrogate conformance``); the targeted tests pin the
rules of :mod:`ebs_surrogate.fmu.slaves.slave_base` one by one, and a deliberately broken
pythonfmu FMU shows that the suite fails when it should.
"""

from __future__ import annotations

import hashlib
import json
import math
import textwrap
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ebs_surrogate.fmu import conformance as fc
from ebs_surrogate.fmu import conformance_episodes as fce
from ebs_surrogate.fmu import conformance_host as fch
from ebs_surrogate.fmu import conformance_worker as fcw
from ebs_surrogate.fmu.slaves.slave_base import MAX_STEP_SAMPLES, sample_target

from .slaves import CONF_ERROR, build_fmu

# Every test here builds or runs FMUs.
pytestmark = pytest.mark.slow

TS = 1e-3


@pytest.fixture(scope="module")
def built(fmus: dict[str, Any], physics_fmu: Path) -> dict[str, Path]:
    """The session's paper, actuator and physics FMUs (see conftest)."""
    return {"paper": fmus["paper"]["fmu"], "actuator": fmus["actuator"]["fmu"],
            "physics": physics_fmu}


@pytest.fixture(scope="module")
def infos(built: dict[str, Path]) -> dict[str, fch.FmuInfo]:
    return {k: fch.load_info(str(p)) for k, p in built.items()}


def _started(info: fch.FmuInfo, t0: float = 0.0) -> fch.Instance:
    inst = fch.Instance(info)
    assert inst.start(t0) == fch.OK
    return inst


# -- the sample clock ---------------------------------------------------------------------------


@pytest.mark.parametrize("t0", [0.0, 11.0, 1000.0, 2e5, -2e5])
@pytest.mark.parametrize("ratio", [1.0, 0.5, 0.1, 0.3, 2.0, 10.0])
def test_accumulated_time_reaches_the_same_samples(t0: float, ratio: float) -> None:
    """`t += h` over 60 s (and from large start times) hits the instants `t0 + i h` does."""
    h = ratio * TS
    n = int(round(60.0 / h))
    t = t0
    for i in range(n):
        t_acc = t + h
        t_idx = t0 + (i + 1) * h
        assert sample_target(t_acc, t0, TS) == sample_target(t_idx, t0, TS), (i, t_acc, t_idx)
        t = t_acc
    assert sample_target(t, t0, TS) == round(60.0 / TS)


def test_old_floor_rule_would_drop_a_sample() -> None:
    """The drift the clock absorbs is real: the former floor(x + 1e-9) rule loses an instant."""
    t, lost = 0.0, None
    for i in range(60_000):
        t += TS
        if math.floor(t / TS + 1e-9) != i + 1:
            lost = i + 1
            break
    assert lost is not None and lost < 20_000
    assert sample_target(t, 0.0, TS) == lost  # the tolerant clock keeps it


def test_accumulated_and_indexed_stepping_bit_identical_60s(infos: dict[str, fch.FmuInfo]) -> None:
    info = infos["actuator"]
    a, b = _started(info), _started(info)
    rng = np.random.default_rng(3)
    vr_in = [v.vr for v in info.of("input", "Real")]
    vr_out = [v.vr for v in info.of("output", "Real")]
    t = 0.0
    u = 0.0
    try:
        for i in range(60_000):
            if i % 50 == 0:
                u = float(rng.uniform(0.0, 10.0))
            for inst in (a, b):
                inst.fmu.setReal(vr_in, [u])
            a.fmu.doStep(t, TS)
            b.fmu.doStep(i * TS, TS)
            t += TS
            if i % 100 == 99:
                assert a.fmu.getReal(vr_out) == b.fmu.getReal(vr_out), i
        assert a.fmu.getReal(vr_out) == b.fmu.getReal(vr_out)
    finally:
        a.close()
        b.close()


# -- refused steps ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "call",
    [(0.0, -TS), (-5 * TS, TS), (7 * TS, TS), (1e10, TS), (0.0, 1e7), (0.0, 1e300),
     (0.0, math.nan), (math.nan, TS), (0.0, math.inf), (0.0, (MAX_STEP_SAMPLES + 1) * TS)],
)
def test_bad_steps_are_discarded_quickly_with_a_message(
    infos: dict[str, fch.FmuInfo], call: tuple[float, float]
) -> None:
    for key in ("actuator", "physics"):
        inst = _started(infos[key])
        ref = _started(infos[key])
        try:
            st, _ = inst.call("doStep", *call)
            assert st == fch.DISCARD, key
            assert any(s == fch.DISCARD and "refused" in m for s, m in inst.messages)
            # Nothing advanced: the next legal step equals a fresh instance's.
            inst.fmu.doStep(0.0, TS)
            ref.fmu.doStep(0.0, TS)
            assert inst.outputs() == ref.outputs()
        finally:
            inst.close()
            ref.close()


def test_do_step_outside_the_stepping_state_is_discarded(infos: dict[str, fch.FmuInfo]) -> None:
    info = infos["paper"]
    inst = fch.Instance(info)
    ref = _started(info)
    try:
        assert inst.call("doStep", 0.0, TS)[0] == fch.DISCARD  # before initialization
        assert inst.start() == fch.OK
        inst.fmu.doStep(0.0, TS)
        ref.fmu.doStep(0.0, TS)
        assert inst.outputs() == ref.outputs()  # the refused step did not advance the clock
        assert inst.call("terminate")[0] == fch.OK
        assert inst.call("doStep", TS, TS)[0] == fch.DISCARD  # after terminate
    finally:
        inst.close()
        ref.close()


def test_a_step_past_a_defined_stop_time_is_refused(infos: dict[str, fch.FmuInfo]) -> None:
    """FMI 2.0.5, 2.1.6 (fmi2Error; pythonfmu can only discard): a step past the stop time of
    setupExperiment is refused and advances nothing; steps that end at it are legal."""
    for key in ("actuator", "physics"):
        inst = fch.Instance(infos[key])
        ref = _started(infos[key])
        try:
            assert inst.start(stop=5 * TS) == fch.OK
            t = 0.0
            for _ in range(5):
                assert inst.call("doStep", t, TS)[0] == fch.OK
                ref.fmu.doStep(t, TS)
                t += TS
            assert inst.call("doStep", t, TS)[0] == fch.DISCARD, key
            assert any(s == fch.DISCARD and "past the stop time" in m for s, m in inst.messages)
            assert inst.outputs() == ref.outputs()
        finally:
            inst.close()
            ref.close()


def test_a_huge_input_is_guarded_not_overflowed(infos: dict[str, fch.FmuInfo]) -> None:
    """pedal_travel = 1e200 used to overflow the evaluator (NaN with OK); the free-run guard
    now bounds the regressor, so the step is OK, the outputs finite and flagged extrapolating."""
    info = infos["paper"]
    inst = _started(info)
    vr_in = [v.vr for v in info.of("input", "Real")]
    vr = {v.name: v.vr for v in info.variables}
    try:
        inst.fmu.setReal(vr_in, [1.0, 1.0])
        inst.fmu.doStep(0.0, TS)
        inst.fmu.setReal(vr_in, [1e200, 1.0])
        assert inst.call("doStep", TS, TS)[0] == fch.OK
        status, outs = inst.outputs()
        assert status == fch.OK and outs and all(math.isfinite(v) for v in outs)
        assert inst.fmu.getBoolean([vr["extrapolating"]]) == [True]
        inst.fmu.setReal(vr_in, [1.0, 1.0])  # back in range: stepping goes on
        assert inst.call("doStep", 2 * TS, TS)[0] == fch.OK
    finally:
        inst.close()


def test_physics_discards_a_nan_input_and_stays_usable(infos: dict[str, fch.FmuInfo]) -> None:
    info = infos["physics"]
    inst, ref = _started(info), _started(info)
    vr_in = [v.vr for v in info.of("input", "Real")]
    try:
        for x in (inst, ref):
            x.fmu.setReal(vr_in, [5.0])
            x.fmu.doStep(0.0, TS)
        inst.fmu.setReal(vr_in, [math.nan])
        assert inst.call("doStep", TS, TS)[0] == fch.DISCARD
        for x in (inst, ref):
            x.fmu.setReal(vr_in, [5.0])
            x.fmu.doStep(TS, TS)
        assert inst.outputs() == ref.outputs()
    finally:
        inst.close()
        ref.close()


# -- accessors and states (pythonfmu: logged error, OK, defined value, nothing changed) ----------


def test_invalid_value_references_are_logged_and_harmless(infos: dict[str, fch.FmuInfo]) -> None:
    info = infos["actuator"]
    inst = _started(info)
    vr = {v.name: v.vr for v in info.variables}
    try:
        assert inst.call("getReal", [0xFFFFFFFF]) == (fch.OK, [0.0])  # not the last Real
        assert inst.call("getBoolean", [999]) == (fch.OK, [False])
        assert inst.call("getBoolean", [vr["actuator_pressure"]]) == (fch.OK, [False])
        assert inst.call("getInteger", [0]) == (fch.OK, [0])
        assert inst.call("getString", [0])[0] == fch.OK
        assert inst.call("setBoolean", [vr["extrapolating"]], [True])[0] == fch.OK
        assert inst.fmu.getBoolean([vr["extrapolating"]]) == [False]
        y0 = inst.fmu.getReal([vr["actuator_pressure_initial"]])
        inst.fmu.setReal([vr["actuator_pressure_initial"]], [y0[0] + 5.0])  # after init
        assert inst.fmu.getReal([vr["actuator_pressure_initial"]]) == y0
        errors = [m for s, m in inst.messages if s == fch.ERROR]
        assert any("4294967295" in m for m in errors)
        assert any("is a Real, not a Boolean" in m for m in errors)
        assert any("cannot be set in the step state" in m for m in errors)
        assert len(errors) >= 7
    finally:
        inst.close()


def test_foreign_and_garbage_states_are_refused(infos: dict[str, fch.FmuInfo]) -> None:
    act, paper = infos["actuator"], infos["paper"]
    a, p = _started(act), _started(paper)
    ref = _started(act)
    try:
        st = p.fmu.getFMUstate()
        blob = p.fmu.serializeFMUstate(st)
        digest, _, payload = blob.partition(b"\n")
        assert json.loads(payload)["format"] == "ebs-fmu-state-2"
        assert digest == hashlib.sha256(payload).hexdigest().encode()
        for data in (blob, blob[: len(blob) // 2], b"\x00\xff" * 40, b"[1, 2]"):
            s_ok, s = a.call("deSerializeFMUstate", data)
            assert s_ok == fch.OK
            assert a.call("setFMUstate", s)[0] == fch.OK
            a.fmu.freeFMUstate(s)
        assert a.call("setFMUstate", st)[0] == fch.OK  # the pointer of another FMU's state
        p.fmu.freeFMUstate(st)
        refusals = [m for s, m in a.messages if s == fch.ERROR and "not restored" in m]
        assert len(refusals) == 5
        assert any("another FMU" in m for m in refusals)
        for x in (a, ref):
            x.fmu.doStep(0.0, TS)
        assert a.outputs() == ref.outputs()
    finally:
        for x in (a, p, ref):
            x.close()


# -- the suite ----------------------------------------------------------------------------------


def test_suite_subset_passes_on_the_project_fmus(built: dict[str, Path]) -> None:
    reports = fc.run_suite(
        [str(built["actuator"]), str(built["paper"]), str(built["physics"])],
        episodes=len(fc.KINDS), seed=1, steps=120, cycles=0, timeout=120, per_process=8,
    )
    for rep in reports:
        assert rep.episodes == len(fc.KINDS)
        assert rep.n_violations == 0, fc.format_report(rep)
        assert rep.counts["illegal calls"] >= 25
        assert rep.calls > 1000


def test_a_copy_of_the_same_fmu_is_not_a_foreign_partner(built: dict[str, Path],
                                                         tmp_path: Path) -> None:
    """Two copies of one FMU (same GUID) are one model: the pair episode's partner state is
    this FMU's own, so restoring it is no violation (it was counted as illegal_accepted)."""
    import shutil

    copy = tmp_path / "copy.fmu"
    shutil.copyfile(built["actuator"], copy)
    pair = fc.KINDS.index("pair") + 1  # the episodes up to the first pair episode
    reports = fc.run_suite([str(built["actuator"]), str(copy)], episodes=pair, seed=1,
                           steps=120, cycles=0, timeout=120, per_process=8)
    for rep in reports:
        assert rep.n_violations == 0, fc.format_report(rep)
        assert rep.counts[fce.PARTNER_SAME_MODEL] == 1


def test_memory_per_instantiate_free_cycle(infos: dict[str, fch.FmuInfo]) -> None:
    heap_kb, _ = fcw.memory_per_cycle(infos["actuator"], 200)
    assert heap_kb <= fc.MEMORY_LIMIT_KB


BROKEN = textwrap.dedent(
    '''
    import math
    from pythonfmu import Fmi2Causality, Fmi2Slave, Real


    class {cls}(Fmi2Slave):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.u = 0.0
            self.y = 0.0
            self.register_variable(Real("u", causality=Fmi2Causality.input))
            self.register_variable(Real("y", causality=Fmi2Causality.output))

        def do_step(self, current_time, step_size):
            self.y = math.nan if abs(self.u) > 5 else self.u  # NaN with OK, no checks at all
            return True
    '''
)


def test_suite_finds_the_faults_of_a_naive_slave(tmp_path: Path) -> None:
    fmu = build_fmu(BROKEN, tmp_path, cls="ConfBroken")
    (rep,) = fc.run_suite([str(fmu)], episodes=len(fc.KINDS), seed=0, steps=120, cycles=0,
                          timeout=60, per_process=8)
    assert rep.counts["nan_after_ok"] > 0
    assert rep.counts["illegal_accepted"] > 0  # e.g. doStep before initialization returns OK
    assert rep.counts["fatal"] > 0  # the pythonfmu accessors it does not override


STICKY = textwrap.dedent(
    '''
    import math
    from pythonfmu import Fmi2Causality, Fmi2Slave, Real


    class {cls}(Fmi2Slave):
        """Refuses a step with a NaN input, but keeps the NaN: every later step is refused."""

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.u = 0.0
            self.y = 0.0
            self.seen = False
            self.register_variable(Real("u", causality=Fmi2Causality.input))
            self.register_variable(Real("y", causality=Fmi2Causality.output))

        def do_step(self, current_time, step_size):
            self.seen = self.seen or not math.isfinite(self.u)
            if self.seen:
                return False
            self.y = self.u
            return True
    '''
)


def test_suite_finds_an_fmu_that_keeps_a_refused_non_finite_input(tmp_path: Path) -> None:
    fmu = build_fmu(STICKY, tmp_path, cls="ConfSticky")
    (rep,) = fc.run_suite([str(fmu)], episodes=3, seed=0, steps=400, cycles=0, timeout=60,
                          per_process=8, kinds=("random",))
    assert rep.counts["stuck_after_discard"] > 0


def test_cli_conformance_arguments(tmp_path: Path, capsys: Any) -> None:
    from ebs_surrogate.cli import main

    assert main(["conformance", str(tmp_path / "missing.fmu")]) == 2
    assert "no such FMU file" in capsys.readouterr().err
    bad = tmp_path / "x.fmu"
    bad.write_bytes(b"not a zip")
    assert main(["conformance", str(bad), "--episodes", "1", "--cycles", "0"]) == 2
    assert main(["conformance", str(bad), "--episodes", "0"]) == 2
    capsys.readouterr()
    # Named up front: the file that is not an FMU, and a --json the run could not write.
    assert main(["conformance", str(bad)]) == 2
    assert f"{bad}: not an FMU (not a zip file)" in capsys.readouterr().err
    good = tmp_path / "z.fmu"
    with zipfile.ZipFile(good, "w") as zf:
        zf.writestr("modelDescription.xml", "<nothing/>")
    for where in (tmp_path, tmp_path / "no" / "r.json"):
        assert main(["conformance", str(good), "--json", str(where)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith(f"{CONF_ERROR} --json {where}")
    # The FMU under test is never replaced by the report; a negative seed is bad input.
    before = good.read_bytes()
    assert main(["conformance", str(good), "--json", str(good)]) == 2
    assert "is the FMU under test" in capsys.readouterr().err
    assert good.read_bytes() == before
    assert main(["conformance", str(good), "--seed", "-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--seed -1: must be a whole number >= 0" in err
    # A folder is not "missing"; an FMU of another FMI version is named as such (it was a raw
    # KeyError of fmpy's parser: 'ScalarVariable').
    folder = tmp_path / "dir.fmu"
    folder.mkdir()
    assert main(["conformance", str(folder)]) == 2
    assert f"{folder}: is a folder, expected an FMU file" in capsys.readouterr().err
    fmi3 = tmp_path / "fmi3.fmu"
    with zipfile.ZipFile(fmi3, "w") as zf:
        # an FMI 2.0 description relabelled 3.0, as the audit made it: fmpy cannot parse it
        zf.writestr("modelDescription.xml", '<?xml version="1.0"?>\n<fmiModelDescription '
                    'fmiVersion="3.0" modelName="m" guid="x"><CoSimulation modelIdentifier="m"/>'
                    '<ModelVariables><ScalarVariable name="u" valueReference="0" '
                    'causality="input"><Real start="0"/></ScalarVariable></ModelVariables>'
                    '<ModelStructure/></fmiModelDescription>')
    assert main(["conformance", str(fmi3)]) == 2
    assert "an FMI 3.0 FMU; the suite checks FMI 2.0 co-simulation FMUs" in \
        capsys.readouterr().err
    from ebs_surrogate.errors import FmuError
    from ebs_surrogate.fmu.host import read_cosim_description

    for path, message in ((folder, "is a folder, expected an FMU file"),
                          (fmi3, "an FMI 3.0 FMU; FMI 2.0 co-simulation FMUs are supported")):
        with pytest.raises(FmuError) as info:
            read_cosim_description(path, "--plant x")
        assert str(info.value) == f"--plant x: {message}"
    assert main(["conformance", str(good), "--cycles", "2"]) == 2
    assert "--cycles 2: too few for a per-cycle memory figure (at least 200" in \
        capsys.readouterr().err

