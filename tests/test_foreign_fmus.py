"""The user-facing FMU commands fed FMUs that are not this project's own.

Each FMU here is a few lines of pythonfmu (built once per module) or a hand-edited copy; every
test checks what the command says of it: a violation named (exit 1), or one line naming the
file when the suite cannot check the FMU at all (exit 2), never a pass for what it did not
check.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any

import pytest

from ebs_surrogate.cli import main
from ebs_surrogate.fmu import conformance as fc

from .slaves import CONF_ERROR, build_fmu

pytestmark = pytest.mark.slow

SLAVE = '''
import math
from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Real


class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.default_experiment = DefaultExperiment(start_time=0.0, step_size=0.001)
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        {step}
'''


def _build(dest: Path, cls: str, step: str) -> Path:
    return build_fmu(SLAVE, dest, cls=cls, step=step)


@pytest.fixture(scope="module")
def foreign(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """``refuses``: every doStep returns Discard (no inputs, so nothing is latched);
    ``nan``: every doStep returns OK with a NaN output."""
    dest = tmp_path_factory.mktemp("foreign")
    return {
        "refuses": _build(dest, "ForeignRefuses", "return False"),
        "nan": _build(dest, "ForeignNan", "self.y = math.nan\n        return True"),
    }


def _rezip(src: Path, dest: Path, keep: Any) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for item in zin.infolist():
            if keep(item.filename):
                zout.writestr(item, zin.read(item.filename))
    return dest


def test_conformance_never_passes_an_fmu_it_never_stepped(foreign: dict[str, Path],
                                                          capsys: Any) -> None:
    # Every legal doStep refused: no output was ever checked, so "0 violations" (exit 0, as
    # it was) would pass an FMU of which nothing was checked.
    code = main(["conformance", str(foreign["refuses"]), "--episodes", "3", "--cycles", "0",
                 "--timeout", "60"])
    out, err = capsys.readouterr()
    assert code == 2
    line = err.strip()
    assert len(line.splitlines()) == 1
    assert line.startswith(f"{CONF_ERROR} {foreign['refuses']}: no doStep went through in 3 "
                           "episodes")
    assert "not checked" in out


def test_conformance_does_not_blame_an_fmu_for_its_partner(foreign: dict[str, Path],
                                                           physics_fmu: Path) -> None:
    # The pair episodes step the next FMU of the command line in between; its NaN outputs
    # were counted as nan_after_ok of the FMU under test (the physics FMU, which has none).
    first, second = fc.run_suite([str(physics_fmu), str(foreign["nan"])], episodes=2, seed=0,
                                 steps=40, cycles=0, timeout=60, per_process=2,
                                 kinds=("pair",))
    assert first.n_violations == 0, first.violations
    assert second.counts["nan_after_ok"] > 0


def test_conformance_refuses_an_fmu_without_a_binary_for_this_platform(
        foreign: dict[str, Path], tmp_path: Path, capsys: Any) -> None:
    # It ran, failed every episode with "host_exception: Cannot find shared library" and
    # reported those as violations of the FMU (exit 1).
    other = _rezip(foreign["nan"], tmp_path / "win64only.fmu", lambda n: "linux64" not in n)
    assert main(["conformance", str(other), "--episodes", "2", "--cycles", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"{CONF_ERROR} {other}: no binary for this platform (binaries/linux64/"
                   "ForeignNan.so; the FMU has win64)")


def test_closed_loop_names_a_plant_without_a_binary_for_this_platform(
        physics_fmu: Path, tmp_path: Path, capsys: Any) -> None:
    # It named fmpy's temporary path: "cannot instantiate the FMU: Cannot find shared library
    # /tmp/ebs-fmu-.../binaries/linux64/physics.so."
    other = _rezip(physics_fmu, tmp_path / "win64only.fmu", lambda n: "linux64" not in n)
    out = tmp_path / "run"
    assert main(["closed-loop", "--plant", str(other), "--scenario", "step_small",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.endswith(f"error: --plant {other}: no binary for this platform (binaries/linux64/"
                        "ebs_physics_plant.so; the FMU has win64)"), err
    assert not out.exists()


def test_conformance_names_a_zip_without_model_description(foreign: dict[str, Path],
                                                          tmp_path: Path, capsys: Any) -> None:
    bare = _rezip(foreign["nan"], tmp_path / "bare.fmu", lambda n: n != "modelDescription.xml")
    assert main(["conformance", str(bare), "--episodes", "1", "--cycles", "0"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"{CONF_ERROR} {bare}: not an FMU (a zip file without modelDescription.xml)")
    # an infinite --timeout was taken, and the poll's OverflowError blamed on the FMU
    assert main(["conformance", str(foreign["nan"]), "--timeout", "inf"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"{CONF_ERROR} --timeout inf: must be a finite number of seconds > 0")


LEAKY = '''
import ctypes
from pythonfmu import Fmi2Causality, Fmi2Slave, Real

_LIBC = ctypes.CDLL(None)
_LIBC.malloc.restype = ctypes.c_void_p
_LIBC.malloc.argtypes = [ctypes.c_size_t]


class {cls}(Fmi2Slave):
    """Allocates 64 kB outside the Python heap per instance and never frees it."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        block = _LIBC.malloc(65536)
        ctypes.memset(block, 1, 65536)
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        return True
'''


def test_conformance_finds_memory_leaked_outside_the_python_heap(tmp_path: Path) -> None:
    # tracemalloc sees only the Python heap: a 64 kB malloc per instance (RSS 66 kB per cycle,
    # as a native FMU's leak) passed the memory check.
    fmu = build_fmu(LEAKY, tmp_path, cls="ForeignLeak")
    (rep,) = fc.run_suite([str(fmu)], episodes=1, seed=0, steps=20, cycles=200, timeout=120,
                          kinds=("random",))
    assert rep.rss_kb_per_cycle is not None and rep.memory_kb_per_cycle is not None
    assert rep.rss_kb_per_cycle - rep.memory_kb_per_cycle > 16.0  # fc.RSS_LIMIT_KB
    assert any("outside the Python heap" in v for v in rep.violations), rep.violations


COUNTER = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Integer

_STEPS = [0]


class {cls}(Fmi2Slave):
    """An Integer output that counts the steps of every instance of the process: a reset or a
    second instance does not start again from 0."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.n = 0
        self.register_variable(Integer("n", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        _STEPS[0] += 1
        self.n = _STEPS[0]
        return True
'''


def test_conformance_compares_outputs_that_are_not_real(tmp_path: Path) -> None:
    # Only Real outputs were read: an FMU of Integer/Boolean outputs passed every reset, state,
    # clock and interleave comparison with empty lists on both sides.
    fmu = build_fmu(COUNTER, tmp_path, cls="ForeignCounter")
    (rep,) = fc.run_suite([str(fmu)], episodes=2, seed=0, steps=20, cycles=0, timeout=120,
                          kinds=("reset", "pair"))
    assert rep.counts["reset_mismatch"] > 0 and rep.counts["interleave_mismatch"] > 0


CHATTY = '''
import sys
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        print("chatty stdout")
        print("chatty stderr", file=sys.stderr)
        return True
'''


def test_conformance_keeps_what_an_fmu_prints_out_of_the_report(tmp_path: Path) -> None:
    # An FMU that prints at every step wrote thousands of lines into the standard output,
    # before and into the report (`conformance X.fmu > report.txt`).
    import subprocess
    import sys

    fmu = build_fmu(CHATTY, tmp_path, cls="ForeignChatty")
    proc = subprocess.run([sys.executable, "-m", "ebs_surrogate.fmu.conformance", str(fmu),
                           "--episodes", "1", "--steps", "5", "--cycles", "0"],
                          capture_output=True, text=True, timeout=300, check=False)
    assert "chatty stdout" not in proc.stdout
    assert proc.stdout.startswith(f"{fmu} (pythonfmu): 1 episodes")
    assert "chatty stdout" in proc.stderr  # still shown, on stderr


NO_INIT = '''
import os
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        if os.environ.get("FOREIGN_NO_INIT"):  # not while it is built
            raise RuntimeError("refuses to instantiate")
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        return True
'''


def test_conformance_memory_check_of_an_fmu_that_cannot_instantiate(
        tmp_path: Path, capfd: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    # fmi2Instantiate answers NULL: the memory worker died with a traceback on stderr, and
    # that was reported as "memory cycles: crash".
    fmu = build_fmu(NO_INIT, tmp_path, cls="ForeignNoInit")
    monkeypatch.setenv("FOREIGN_NO_INIT", "1")
    (rep,) = fc.run_suite([str(fmu)], episodes=1, seed=0, steps=5, cycles=200, timeout=60,
                          kinds=("random",))
    assert rep.counts["crash"] == 0
    assert any(v.startswith("memory cycles: host_exception: ") for v in rep.violations)
    assert "Traceback" not in capfd.readouterr().err


HANG_INIT = '''
import os
import time
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        if os.environ.get("FOREIGN_HANG"):  # not while it is built
            time.sleep(3600)
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        return True
'''


def test_conformance_memory_check_of_an_fmu_that_hangs_ends_after_timeout(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # A hang in fmi2Instantiate: the episode ended after --timeout, the memory check only
    # after --timeout + --cycles seconds (203 s here, for --timeout 3).
    import time

    fmu = build_fmu(HANG_INIT, tmp_path, cls="ForeignHang")
    monkeypatch.setenv("FOREIGN_HANG", "1")
    start = time.monotonic()
    (rep,) = fc.run_suite([str(fmu)], episodes=1, seed=0, steps=5, cycles=200, timeout=3,
                          kinds=("random",))
    assert rep.counts["hang"] == 2 and "memory cycles: hang" in rep.violations
    assert time.monotonic() - start < 60


NO_OUTPUTS = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))

    def do_step(self, current_time, step_size):
        return True
'''


def test_conformance_says_when_an_fmu_has_no_outputs_to_compare(tmp_path: Path) -> None:
    # "state_mismatch 0, reset_mismatch 0, ..." of an FMU with no output: nothing was compared.
    fmu = build_fmu(NO_OUTPUTS, tmp_path, cls="ForeignNoOut")
    (rep,) = fc.run_suite([str(fmu)], episodes=1, seed=0, steps=5, cycles=0, timeout=60,
                          kinds=("reset",))
    assert "the FMU has no outputs" in fc.format_report(rep)
    assert rep.to_dict()["outputs"] == 0


INTEGER_INPUT = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Integer


class {cls}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.gear = 0
        self.torque = 0
        self.register_variable(Integer("gear", causality=Fmi2Causality.input))
        self.register_variable(Integer("torque", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.torque = 2 * self.gear
        return True
'''


def test_conformance_says_which_inputs_it_never_varied(tmp_path: Path) -> None:
    # The episodes set Real inputs only; an Integer input stayed at its start value unsaid.
    fmu = build_fmu(INTEGER_INPUT, tmp_path, cls="ForeignGear")
    (rep,) = fc.run_suite([str(fmu)], episodes=1, seed=0, steps=5, cycles=0, timeout=60,
                          kinds=("reset",))
    assert ("note: 1 input(s) not Real (gear) held at their start values"
            in fc.format_report(rep))
    assert rep.to_dict()["inputs_not_varied"] == ["gear"]


def test_conformance_refuses_an_fmu_instantiated_only_once_per_process(
        foreign: dict[str, Path], tmp_path: Path, capsys: Any) -> None:
    # The suite runs two instances side by side (state, reset, pair, illegal, memory): an FMU
    # that declares it cannot be was failed for refusing the second one (exit 1, a traceback
    # of the memory worker).
    once = tmp_path / "once.fmu"
    with zipfile.ZipFile(foreign["nan"]) as zin, zipfile.ZipFile(once, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(b'canBeInstantiatedOnlyOncePerProcess="false"',
                                    b'canBeInstantiatedOnlyOncePerProcess="true"')
                assert b'OncePerProcess="true"' in data
            zout.writestr(item, data)
    assert main(["conformance", str(once), "--episodes", "2", "--cycles", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith(f"{CONF_ERROR} {once}: declares canBeInstantiatedOnlyOncePerProcess")


def test_conformance_names_the_fmu_it_cannot_extract(foreign: dict[str, Path], tmp_path: Path,
                                                     capsys: Any) -> None:
    # A damaged member (bad CRC-32) of the first of two FMUs: the line named both files.
    data = bytearray(foreign["nan"].read_bytes())
    with zipfile.ZipFile(foreign["nan"]) as zf:
        info = next(i for i in zf.infolist() if i.filename.endswith(".so"))
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra) + 100
    for k in range(start, start + 200):
        data[k] ^= 0xFF
    bad = tmp_path / "damaged.fmu"
    bad.write_bytes(bytes(data))
    assert main(["conformance", str(bad), str(foreign["refuses"]), "--episodes", "1",
                 "--cycles", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"{CONF_ERROR} {bad}: cannot extract the FMU: ")
    assert str(foreign["refuses"]) not in err


def test_conformance_stops_an_fmu_that_hangs_in_every_episode(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # Every episode waited --timeout: 300 episodes of the default 120 s were 10 hours.
    fmu = build_fmu(HANG_INIT, tmp_path, cls="ForeignHang")
    monkeypatch.setenv("FOREIGN_HANG", "1")
    (rep,) = fc.run_suite([str(fmu)], episodes=8, seed=0, steps=5, cycles=0, timeout=2,
                          kinds=("random",))
    assert rep.episodes == 3 and rep.counts["hang"] == 3
    assert "stopped after 3 hangs in a row: episodes 3 to 7 not run" in rep.violations


def test_a_model_exchange_fmu_is_named_as_such(foreign: dict[str, Path], tmp_path: Path,
                                               capsys: Any) -> None:
    # "x.fmu: x.fmu: not a co-simulation FMU" (the path twice) in conformance, "no
    # co-simulation interface" in closed-loop.
    me = tmp_path / "me.fmu"
    with zipfile.ZipFile(foreign["nan"]) as zin, zipfile.ZipFile(me, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(b"<CoSimulation", b"<ModelExchange")
            zout.writestr(item, data)
    text = "a Model Exchange FMU without a co-simulation interface"
    assert main(["conformance", str(me), "--episodes", "1", "--cycles", "0"]) == 2
    assert capsys.readouterr().err.strip().startswith(f"{CONF_ERROR} {me}: {text}")
    assert main(["closed-loop", "--plant", str(me), "--scenario", "step_small",
                 "--out", str(tmp_path / "run")]) == 2
    assert f"--plant {me}: {text}" in capsys.readouterr().err


def test_conformance_refuses_more_steps_than_an_episode_can_hold(
        foreign: dict[str, Path], capsys: Any) -> None:
    # --steps 1000000000 was taken: planned as lists of tens of GB, or run past --timeout,
    # which the report counts against the FMU (host_exception, hang).
    assert main(["conformance", str(foreign["nan"]), "--steps", "1000000000"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"{CONF_ERROR} --steps 1000000000: at most 1000000 (an episode holds its planned steps in "
        "memory and must end within --timeout)")


def test_conformance_timeout_does_not_count_the_workers_start(
        foreign: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # The start of a worker (spawn, the imports of numpy and fmpy) counted against the first
    # episode's --timeout: where Python starts slowly, every episode of a fast FMU was a
    # "hang" (physics.fmu with --timeout 0.3 here). A start made 1 s slow shows it.
    import os

    (tmp_path / "sitecustomize.py").write_text("import time\ntime.sleep(1.0)\n")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path),
                                                       os.environ.get("PYTHONPATH", "")]))
    (rep,) = fc.run_suite([str(foreign["nan"])], episodes=2, seed=0, steps=5, cycles=0,
                          timeout=0.6, per_process=1, kinds=("random",))
    assert rep.counts["hang"] == 0, rep.violations
    assert rep.counts["nan_after_ok"] > 0  # the episodes ran


FATAL_IN_CYCLES = '''
import os
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class {cls}(Fmi2Slave):
    steps = 0
    fatal = False

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        cls = type(self)
        cls.steps += 1
        at = os.environ.get("FOREIGN_FATAL_AT")  # not while it is built
        if at and cls.steps >= int(at):
            cls.fatal = True
            raise RuntimeError("corrupted")  # pythonfmu answers fmi2Fatal
        return True

    def terminate(self):
        if type(self).fatal:
            with open(os.environ["FOREIGN_CALLED_AFTER_FATAL"], "a") as fh:
                fh.write("terminate\\n")
'''


def test_conformance_memory_check_calls_no_instance_after_a_fatal(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # fmi2Fatal corrupts every instance of the FMU (FMI 2.0.5, 2.1.3): the memory check still
    # terminated and freed the instance it keeps alive during the cycles.
    fmu = build_fmu(FATAL_IN_CYCLES, tmp_path, cls="ForeignFatalCycles")
    called = tmp_path / "called_after_fatal.txt"
    monkeypatch.setenv("FOREIGN_FATAL_AT", "100")  # in the memory cycles
    monkeypatch.setenv("FOREIGN_CALLED_AFTER_FATAL", str(called))
    (rep,) = fc.run_suite([str(fmu)], episodes=1, seed=0, steps=5, cycles=200, timeout=60,
                          kinds=("random",))
    assert any(v.startswith("memory cycles: fatal: ") for v in rep.violations), rep.violations
    assert not called.exists(), called.read_text()
