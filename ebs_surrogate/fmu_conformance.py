"""FMI 2.0 co-simulation conformance suite for any FMU (fmpy host, one subprocess per batch).

Usage::

    python -m ebs_surrogate.fmu_conformance X.fmu [Y.fmu ...] [--episodes 300] [--seed 0]

Every FMU is read from its ``modelDescription.xml`` (fmpy), so the suite runs against any
co-simulation FMU: the pythonfmu surrogate and physics FMUs of this project as well as a native
one.  An *episode* is one seeded scenario run in a worker subprocess; a crash (the worker dies)
or a hang (no answer within ``--timeout`` seconds) is recorded for that episode and a new worker
takes the next one.  Episode kinds, in turn:

``random``
    a legal random call sequence: setup (random start time), random parameters, inputs around
    their start values and hostile ones (NaN, +-inf, +-1e308, 1e200, far outside), step sizes
    ``Ts``, multiples, tiny, odd and large, time accumulated ``t += h``; after every ``fmi2OK``
    all Real outputs must be finite; a refused step is followed by a reset or by more steps.
``state``
    get/set and serialize/deserialize round trips: the steps after a restore (in the same and in
    a second instance) must repeat bit for bit.
``clock``
    the same inputs stepped with accumulated time and with integer-indexed time ``t0 + i h``
    must give bit-identical outputs.
``reset``
    a sequence after ``fmi2Reset`` must equal the same sequence on a fresh instance.
``pair``
    two instances of the FMU and (when given) one of the next FMU on the command line stepped
    interleaved must each equal a solo run; states of the other FMU must be refused.
``illegal``
    illegal calls (wrong state, bad value references and types, bad steps, garbage states).
    Each must be answered with ``fmi2Error`` or ``fmi2Discard``; where the runtime cannot
    (pythonfmu 0.7: accessors and state calls only return OK or Fatal) it must log an error,
    return a finite defined value and change nothing (checked against a reference instance).
    ``doStep`` must always refuse with Discard or Error.

Independently, ``--cycles`` instantiate/free cycles measure the memory growth per cycle.
``fmi2Fatal`` is a violation everywhere.  Exit code 0 when every FMU passes, 1 on violations,
2 on bad arguments.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import gc
import json
import math
import multiprocessing as mp
import os
import sys
import tempfile
import traceback
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["KINDS", "FmuReport", "run_suite", "main"]

#: Episode kinds, taken in turn.
KINDS = ("random", "state", "clock", "random", "reset", "pair", "illegal", "random")

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
_STATUS = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal"}
HOSTILE = (math.nan, math.inf, -math.inf, 1e308, -1e308, 1e200, -1e200)
#: Memory growth per instantiate/free cycle the suite accepts, in kB.
MEMORY_LIMIT_KB = 2.0


# -- the host -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Var:
    """One scalar variable of the model description."""

    name: str
    vr: int
    type: str
    causality: str
    start: Any


@dataclass
class FmuInfo:
    """What the suite needs to know of one FMU (read with fmpy)."""

    path: str
    unzip_dir: str
    guid: str
    identifier: str
    pythonfmu: bool
    ts: float
    can_state: bool
    can_serialize: bool
    variables: list[Var]

    def of(self, causality: str, type_: str | None = None) -> list[Var]:
        return [v for v in self.variables
                if v.causality == causality and (type_ is None or v.type == type_)]


def load_info(path: str, unzip_dir: str | None = None) -> FmuInfo:
    """Read the model description of ``path`` and extract it (once) to ``unzip_dir``."""
    from fmpy import extract, read_model_description

    md = read_model_description(path, validate=False)
    if md.coSimulation is None:
        raise ValueError(f"{path}: not a co-simulation FMU")
    unzip = unzip_dir or extract(path)
    variables = []
    for sv in md.modelVariables:
        start: Any = sv.start
        if sv.type == "Real":
            start = float(start) if start is not None else 0.0
        elif sv.type == "Boolean":
            start = str(start).lower() in ("true", "1") if start is not None else False
        elif sv.type in ("Integer", "Enumeration"):
            start = int(start) if start is not None else 0
        variables.append(Var(sv.name, int(sv.valueReference), sv.type, sv.causality, start))
    de = md.defaultExperiment
    ts = float(de.stepSize) if de is not None and de.stepSize else 1e-3
    cs = md.coSimulation
    return FmuInfo(
        path=path, unzip_dir=unzip, guid=md.guid, identifier=cs.modelIdentifier,
        pythonfmu=(md.generationTool or "").startswith("PythonFMU"), ts=ts,
        can_state=bool(cs.canGetAndSetFMUstate), can_serialize=bool(cs.canSerializeFMUstate),
        variables=variables,
    )


_libc = ctypes.CDLL(None)
_libc.calloc.restype = ctypes.c_void_p
_libc.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
_libc.free.argtypes = [ctypes.c_void_p]


_MESSAGES: dict[str, list[tuple[int, str]]] = {}  # log messages by (unique) instance name
_CALLBACKS: list[Any] = []


def _callbacks() -> Any:
    """One set of FMI callbacks for the process.

    fmpy's ``addLoggerProxy`` formats the variadic message in C and keeps a single Python logger
    per process, so messages are told apart by their (unique) instance name.
    """
    if _CALLBACKS:
        return _CALLBACKS[0]
    from fmpy.fmi2 import (
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
    )
    from fmpy.logging import addLoggerProxy

    def logger(env: Any, inst: Any, status: int, category: Any, message: bytes) -> None:
        name = (inst or b"").decode("utf-8", "replace")
        text = (message or b"").decode("utf-8", "replace")
        _MESSAGES.setdefault(name, []).append((int(status), text))

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(lambda n, size: _libc.calloc(n, size))
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(lambda ptr: _libc.free(ptr))
    addLoggerProxy(ctypes.byref(cb))
    _CALLBACKS.append(cb)
    return cb


class Instance:
    """One FMU instance through fmpy's ``FMU2Slave``, with statuses instead of exceptions."""

    _count = 0

    def __init__(self, info: FmuInfo, name: str = "conf") -> None:
        from .fmu_host import instantiate_slave

        Instance._count += 1
        unique = f"{name}#{Instance._count}"
        self.info = info
        self.messages: list[tuple[int, str]] = []
        _MESSAGES[unique] = self.messages
        self.fmu = instantiate_slave(info.unzip_dir, info.guid, info.identifier,
                                     instance_name=unique, callbacks=_callbacks(),
                                     logging_on=True)
        self.vr = {v.name: v.vr for v in info.variables}
        self.alive = True
        self.t = 0.0

    def call(self, fname: str, *args: Any) -> tuple[int, Any]:
        """Call ``FMU2Slave.fname``; return (status, result or None).

        Raises :class:`FatalStop` on ``fmi2Fatal``: no further call is allowed on any instance.
        """
        from fmpy.fmi1 import FMICallException

        try:
            return OK, getattr(self.fmu, fname)(*args)
        except FMICallException as exc:
            if int(exc.status) == FATAL:
                self.alive = False
                raise FatalStop(f"{fname}{_short(args)} returned Fatal") from None
            return int(exc.status), None

    def errors_since(self, mark: int) -> int:
        return sum(1 for st, _ in self.messages[mark:] if st >= ERROR)

    def start(self, t0: float = 0.0, params: dict[str, Any] | None = None) -> int:
        """setupExperiment, initialization with ``params``; worst status."""
        worst = self.call("setupExperiment", None, t0)[0]
        worst = max(worst, self.call("enterInitializationMode")[0])
        for name, value in (params or {}).items():
            kind = "setBoolean" if isinstance(value, bool) else "setReal"
            worst = max(worst, self.call(kind, [self.vr[name]], [value])[0])
        return max(worst, self.call("exitInitializationMode")[0])

    def outputs(self) -> tuple[int, list[float]]:
        vrs = [v.vr for v in self.info.of("output", "Real")]
        st, vals = self.call("getReal", vrs)
        return st, list(vals) if vals is not None else []

    def close(self) -> None:
        if self.alive:
            self.call("terminate")
            self.fmu.freeInstance()
            self.alive = False
            _MESSAGES.pop(self.fmu.instanceName, None)


class FatalStop(Exception):
    """An FMU answered fmi2Fatal; the episode ends without touching its instances again."""


def _short(args: tuple[Any, ...]) -> str:
    text = ", ".join(repr(a) if isinstance(a, int | float | list) else type(a).__name__
                     for a in args)
    return f"({text[:80]})"


# -- episodes -------------------------------------------------------------------------------------


@dataclass
class Episode:
    """Outcome of one episode."""

    kind: str
    calls: int = 0
    violations: list[str] = field(default_factory=list)
    counts: Counter[str] = field(default_factory=Counter)
    fatal: bool = False

    def fail(self, category: str, detail: str) -> None:
        self.counts[category] += 1
        if len(self.violations) < 5:
            self.violations.append(f"{category}: {detail}")


class _Run:
    """Shared machinery of the episodes of one FMU."""

    def __init__(self, info: FmuInfo, rng: np.random.Generator, ep: Episode,
                 other: FmuInfo | None) -> None:
        self.info, self.rng, self.ep, self.other = info, rng, ep, other
        self.inputs = info.of("input", "Real")
        self.params = info.of("parameter", "Real") + info.of("parameter", "Boolean")
        self.instances: list[Instance] = []

    def new(self, info: FmuInfo | None = None, name: str = "conf") -> Instance:
        inst = Instance(info or self.info, name)
        self.instances.append(inst)
        return inst

    def close(self) -> None:
        for inst in self.instances:
            with contextlib.suppress(Exception):
                inst.close()

    def check(self, inst: Instance, status: int, what: str) -> int:
        self.ep.calls += 1
        if status == FATAL:
            self.ep.fail("fatal", what)
        return status

    def random_params(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for p in self.params:
            if self.rng.random() < 0.5:
                continue
            if p.type == "Boolean":
                out[p.name] = bool(self.rng.random() < 0.5)
            else:
                out[p.name] = float(p.start * (1 + 0.1 * self.rng.normal()))
        return out

    def legal_input(self, var: Var) -> float:
        scale = max(abs(var.start), 1.0)
        return float(var.start + scale * self.rng.choice([0.1, 1.0, 10.0])
                     * self.rng.uniform(-1.0, 1.0))

    def step_size(self) -> float:
        ts, r = self.info.ts, self.rng.random()
        if r < 0.4:
            return ts
        if r < 0.55:
            return ts * int(self.rng.integers(2, 11))
        if r < 0.65:
            return ts * float(10.0 ** self.rng.uniform(-6, -1))  # tiny
        if r < 0.95:
            return ts * float(self.rng.uniform(0.1, 3.7))  # odd
        return ts * float(self.rng.uniform(50, 500))  # large

    def step_checked(self, inst: Instance, t: float, h: float) -> tuple[int, list[float]]:
        """doStep; after OK every Real output must be finite."""
        st = self.check(inst, inst.call("doStep", t, h)[0], f"doStep({t!r}, {h!r})")
        if st > WARNING:
            self.ep.counts[f"doStep {_STATUS.get(st, st)}"] += 1
            return st, []
        gst, y = inst.outputs()
        self.check(inst, gst, "getReal(outputs)")
        bad = [v for v in y if not math.isfinite(v)]
        if bad:
            self.ep.fail("nan_after_ok", f"doStep({t!r}, {h!r}) returned OK, outputs {y}")
        return st, y

    def set_inputs(self, inst: Instance, values: list[float]) -> None:
        if self.inputs:
            st = inst.call("setReal", [v.vr for v in self.inputs], values)[0]
            self.check(inst, st, "setReal(inputs)")


def _episode_random(run: _Run, n_steps: int) -> None:
    inst = run.new()
    t0 = float(run.rng.choice([0.0, 0.0, 1.5, 100.0 * run.info.ts]))
    params = run.random_params()
    run.check(inst, inst.start(t0, params), "initialization")
    t = t0
    for _ in range(n_steps):
        hostile = run.rng.random() < 0.04
        values = [run.legal_input(v) for v in run.inputs]
        if hostile and values:
            values[int(run.rng.integers(len(values)))] = float(run.rng.choice(HOSTILE))
        if run.rng.random() < 0.3 or hostile:
            run.set_inputs(inst, values)
        h = run.step_size()
        st, _ = run.step_checked(inst, t, h)
        if st <= WARNING:
            t += h
        elif st >= ERROR or run.rng.random() < 0.5:
            run.check(inst, inst.call("reset")[0], "reset")
            run.check(inst, inst.start(t0, params), "initialization after reset")
            t = t0
        else:  # continue after a Discard with legal inputs
            run.set_inputs(inst, [v.start for v in run.inputs])


def _drive(run: _Run, inst: Instance, t: float, plan: list[tuple[list[float], float]]
           ) -> list[tuple[int, list[float]]]:
    """Step ``plan`` (inputs, h) from ``t``; return (status, outputs) per step."""
    out = []
    for values, h in plan:
        run.set_inputs(inst, values)
        st, y = run.step_checked(inst, t, h)
        out.append((st, y))
        if st <= WARNING:
            t += h
    return out


def _plan(run: _Run, n: int, grid: bool = False) -> list[tuple[list[float], float]]:
    return [([run.legal_input(v) for v in run.inputs], run.info.ts if grid else run.step_size())
            for _ in range(n)]


def _episode_state(run: _Run, n_steps: int) -> None:
    if not run.info.can_state:
        run.ep.counts["skipped (no FMU state)"] += 1
        return
    a = run.new(name="a")
    run.check(a, a.start(), "initialization")
    prefix = _plan(run, n_steps // 2)
    done = _drive(run, a, 0.0, prefix)
    t = sum(h for (_, h), (st, _) in zip(prefix, done, strict=True) if st <= WARNING)
    st, state = a.call("getFMUstate")
    if run.check(a, st, "getFMUstate") > WARNING:
        return
    tail = _plan(run, n_steps // 2)
    first = _drive(run, a, t, tail)
    run.check(a, a.call("setFMUstate", state)[0], "setFMUstate")
    again = _drive(run, a, t, tail)
    if again != first:
        run.ep.fail("state_mismatch", "redo after setFMUstate differs")
    if not run.info.can_serialize:
        return
    st, blob = a.call("serializeFMUstate", state)
    if run.check(a, st, "serializeFMUstate") > WARNING:
        return
    b = run.new(name="b")
    run.check(b, b.start(), "initialization")
    st, restored = b.call("deSerializeFMUstate", blob)
    if run.check(b, st, "deSerializeFMUstate") <= WARNING:
        run.check(b, b.call("setFMUstate", restored)[0], "setFMUstate(deserialized)")
        if _drive(run, b, t, tail) != first:
            run.ep.fail("state_mismatch", "redo in a second instance after deserialize differs")
        b.call("freeFMUstate", restored)
    a.call("freeFMUstate", state)


def _episode_clock(run: _Run, n_steps: int) -> None:
    ts = run.info.ts
    h = ts * float(run.rng.choice([1.0, 1.0, 0.5, 0.25, 0.1, 2.0, 10.0, 0.3, 1.7]))
    t0 = float(run.rng.choice([0.0, 1.5, 11.0, 1000.0]))
    n_steps *= 5  # cheap steps; drift needs many of them
    a, b = run.new(name="acc"), run.new(name="idx")
    run.check(a, a.start(t0), "initialization")
    run.check(b, b.start(t0), "initialization")
    t_acc = t0
    values = [v.start for v in run.inputs]
    for i in range(n_steps):
        if run.rng.random() < 0.1:
            values = [run.legal_input(v) for v in run.inputs]
        run.set_inputs(a, values)
        run.set_inputs(b, values)
        sa, ya = run.step_checked(a, t_acc, h)
        sb, yb = run.step_checked(b, t0 + i * h, h)
        t_acc += h
        if (sa, ya) != (sb, yb):
            run.ep.fail("clock_mismatch", f"h={h!r} step {i}: accumulated time gives "
                        f"{_STATUS.get(sa)} {ya}, integer-indexed {_STATUS.get(sb)} {yb}")
            return
        if sa > WARNING:
            return


def _episode_reset(run: _Run, n_steps: int) -> None:
    a = run.new(name="a")
    run.check(a, a.start(), "initialization")
    _drive(run, a, 0.0, _plan(run, n_steps // 3))
    run.check(a, a.call("reset")[0], "reset")
    t0 = float(run.rng.choice([0.0, 2.0]))
    params = run.random_params()
    run.check(a, a.start(t0, params), "initialization after reset")
    plan = _plan(run, n_steps // 2)
    y_reset = [a.outputs()] + _drive(run, a, t0, plan)
    b = run.new(name="fresh")
    run.check(b, b.start(t0, params), "initialization")
    y_fresh = [b.outputs()] + _drive(run, b, t0, plan)
    if y_reset != y_fresh:
        run.ep.fail("reset_mismatch", "a reset instance differs from a fresh one")


def _episode_pair(run: _Run, n_steps: int) -> None:
    plan = _plan(run, n_steps // 2)
    solo = run.new(name="solo")
    run.check(solo, solo.start(), "initialization")
    y_solo = _drive(run, solo, 0.0, plan)
    a1, a2 = run.new(name="a1"), run.new(name="a2")
    other = run.new(run.other, name="other") if run.other is not None else None
    for inst in (a1, a2, other):
        if inst is not None:
            run.check(inst, inst.start(), "initialization")
    o_inputs = run.other.of("input", "Real") if run.other else []
    ys: dict[str, list[Any]] = {"a1": [], "a2": []}
    t1 = t2 = to = 0.0
    for values, h in plan:  # interleaved: a1, other, a2
        run.set_inputs(a1, values)
        ys["a1"].append(run.step_checked(a1, t1, h))
        if other is not None:
            if o_inputs:
                other.call("setReal", [v.vr for v in o_inputs], [v.start for v in o_inputs])
            run.step_checked(other, to, run.other.ts if run.other else h)
            to += run.other.ts if run.other else h
        run.set_inputs(a2, values)
        ys["a2"].append(run.step_checked(a2, t2, h))
        t1 += h
        t2 += h
    for key in ("a1", "a2"):
        if ys[key] != y_solo:
            run.ep.fail("interleave_mismatch", f"instance {key} interleaved differs from solo")
    if other is None or not (run.info.can_state and run.info.can_serialize):
        return
    # A state of another FMU must be refused and change nothing.
    st, state = other.call("getFMUstate")
    if st > WARNING:
        return
    st, blob = other.call("serializeFMUstate", state)
    other.call("freeFMUstate", state)
    if st > WARNING:
        return
    ref = run.new(name="ref")
    run.check(ref, ref.start(), "initialization")
    target = run.new(name="target")
    run.check(target, target.start(), "initialization")

    def foreign(inst: Instance) -> int:
        st, s = inst.call("deSerializeFMUstate", blob)
        if st > WARNING:
            return st
        st = inst.call("setFMUstate", s)[0]
        inst.call("freeFMUstate", s)
        return st

    _expect_refusal(run, target, ref, "setFMUstate(state of another FMU)", foreign)


def _expect_refusal(run: _Run, inst: Instance, ref: Instance | None, what: str,
                    probe: Callable[[Instance], int], *, step_call: bool = False) -> int:
    """Run ``probe`` on ``inst``; it must be refused; under leniency nothing may change.

    Returns the status of the probe.
    """
    mark = len(inst.messages)
    status = run.check(inst, probe(inst), what)
    run.ep.counts["illegal calls"] += 1
    if status in (DISCARD, ERROR):
        if not step_call and not run.info.pythonfmu and status != ERROR:
            run.ep.fail("illegal_status", f"{what}: {_STATUS[status]}, expected Error")
        return status
    # OK or Warning: only acceptable where pythonfmu cannot return anything else.
    if step_call or not run.info.pythonfmu:
        run.ep.fail("illegal_accepted", f"{what} returned {_STATUS[status]}")
        return status
    if ref is not None:
        plan = _plan(run, 5, grid=True)
        t = _time_of(inst)
        if _drive(run, inst, t, plan) != _drive(run, ref, t, plan):
            run.ep.fail("illegal_changed_state", f"{what} changed the instance")
    # Messages may reach the host with a later call, so look up to the end of the steps above.
    if inst.errors_since(mark) == 0:
        run.ep.fail("illegal_silent", f"{what} returned OK without logging an error")
    return status


def _time_of(inst: Instance) -> float:
    return inst.t


def _illegal_probes(run: _Run) -> list[tuple[str, Callable[[Instance], int], dict[str, Any]]]:
    info = run.info
    ts = info.ts
    reals = info.of("output", "Real")
    bool_out = info.of("output", "Boolean")
    params = info.of("parameter", "Real")
    bool_params = info.of("parameter", "Boolean")
    real_vr = reals[0].vr if reals else 0
    used = {v.vr for v in info.variables}
    free_vr = max(used | {0}) + 1000
    probes: list[tuple[str, Callable[[Instance], int], dict[str, Any]]] = [
        ("doStep(t, -Ts)", lambda i: i.call("doStep", _time_of(i), -ts)[0], {"step": True}),
        ("doStep(t - 5 Ts, Ts) (backwards)",
         lambda i: i.call("doStep", _time_of(i) - 5 * ts, ts)[0],
         {"step": True}),
        ("doStep(t + 5 Ts, Ts) (forward jump)",
         lambda i: i.call("doStep", _time_of(i) + 5 * ts, ts)[0],
         {"step": True}),
        ("doStep(1e10, Ts)", lambda i: i.call("doStep", 1e10, ts)[0], {"step": True}),
        ("doStep(t, 1e7)", lambda i: i.call("doStep", _time_of(i), 1e7)[0], {"step": True}),
        ("doStep(t, 1e300)", lambda i: i.call("doStep", _time_of(i), 1e300)[0], {"step": True}),
        ("doStep(t, nan)", lambda i: i.call("doStep", _time_of(i), math.nan)[0], {"step": True}),
        ("doStep(nan, Ts)", lambda i: i.call("doStep", math.nan, ts)[0], {"step": True}),
        ("doStep(t, inf)", lambda i: i.call("doStep", _time_of(i), math.inf)[0], {"step": True}),
        ("getReal([0xFFFFFFFF])", lambda i: _get_finite(run, i, [0xFFFFFFFF]), {}),
        (f"getReal([{free_vr}])", lambda i: _get_finite(run, i, [free_vr]), {}),
        (f"setReal([{free_vr}])", lambda i: i.call("setReal", [free_vr], [1.0])[0], {}),
        ("setReal([0xFFFFFFFF])", lambda i: i.call("setReal", [0xFFFFFFFF], [1.0])[0], {}),
        (f"getBoolean([{free_vr}])", lambda i: i.call("getBoolean", [free_vr])[0], {}),
        ("getBoolean on a Real", lambda i: i.call("getBoolean", [real_vr])[0], {}),
        ("getInteger on a Real", lambda i: i.call("getInteger", [real_vr])[0], {}),
        ("getString on a Real", lambda i: i.call("getString", [real_vr])[0], {}),
        ("setInteger on a Real", lambda i: i.call("setInteger", [real_vr], [1])[0], {}),
        ("setString on a Real", lambda i: i.call("setString", [real_vr], ["x"])[0], {}),
        ("setupExperiment after initialization",
         lambda i: i.call("setupExperiment", None, 5.0)[0], {}),
        ("enterInitializationMode after initialization",
         lambda i: i.call("enterInitializationMode")[0], {}),
    ]
    def setter(fname: str, vr: int, value: Any) -> Callable[[Instance], int]:
        return lambda i: i.call(fname, [vr], [value])[0]

    for v in reals[:2]:
        probes.append((f"setReal on output `{v.name}`", setter("setReal", v.vr, 123.0), {}))
    for v in bool_out[:1]:
        probes.append((f"setBoolean on output `{v.name}`", setter("setBoolean", v.vr, True), {}))
    for v in params[:1]:
        probes.append((f"setReal on parameter `{v.name}` after initialization",
                       setter("setReal", v.vr, float(v.start) + 1.0), {}))
    for v in bool_params[:1]:
        probes.append((f"setBoolean on parameter `{v.name}` after initialization",
                       setter("setBoolean", v.vr, not v.start), {}))
    if info.can_state and info.can_serialize:
        def deserialize(blob: bytes) -> Callable[[Instance], int]:
            def probe(i: Instance) -> int:
                st, s = i.call("deSerializeFMUstate", blob)
                if st > WARNING:
                    return st
                st = i.call("setFMUstate", s)[0]
                i.call("freeFMUstate", s)
                return st
            return probe

        def truncated(i: Instance) -> int:
            st, s = i.call("getFMUstate")
            if st > WARNING:
                return st
            st, blob = i.call("serializeFMUstate", s)
            i.call("freeFMUstate", s)
            if st > WARNING:
                return st
            return deserialize(blob[: len(blob) // 2])(i)

        probes.append(("deSerializeFMUstate(truncated bytes) + setFMUstate", truncated, {}))
        probes.append(("deSerializeFMUstate(garbage) + setFMUstate",
                       deserialize(bytes(range(256)) * 3), {}))
    return probes


def _get_finite(run: _Run, inst: Instance, vrs: list[int]) -> int:
    """getReal of invalid references: if answered OK, the values must be finite."""
    st, vals = inst.call("getReal", vrs)
    if st <= WARNING and not all(math.isfinite(v) for v in vals):
        run.ep.fail("nan_after_ok", f"getReal({vrs}) returned OK with {vals}")
    return st


def _episode_illegal(run: _Run, n_steps: int) -> None:
    ts = run.info.ts
    # Calls before/after the stepping state.
    inst = run.new(name="early")
    status = _expect_refusal(run, inst, None, "doStep before initialization",
                             lambda i: i.call("doStep", 0.0, ts)[0], step_call=True)
    if status == DISCARD:  # after fmi2Error the instance is unusable (FMI 2.0, 2.1.3)
        run.check(inst, inst.start(), "initialization")
        ref = run.new(name="early-ref")
        run.check(ref, ref.start(), "initialization")
        plan = _plan(run, 5, grid=True)
        if _drive(run, inst, 0.0, plan) != _drive(run, ref, 0.0, plan):
            run.ep.fail("illegal_changed_state",
                        "doStep before initialization advanced the FMU")
    inst = run.new(name="init")
    run.check(inst, inst.call("setupExperiment", None, 0.0)[0], "setupExperiment")
    run.check(inst, inst.call("enterInitializationMode")[0], "enterInitializationMode")
    _expect_refusal(run, inst, None, "doStep in initialization mode",
                    lambda i: i.call("doStep", 0.0, ts)[0], step_call=True)
    inst = run.new(name="term")
    run.check(inst, inst.start(), "initialization")
    run.check(inst, inst.call("terminate")[0], "terminate")
    _expect_refusal(run, inst, None, "doStep after terminate",
                    lambda i: i.call("doStep", 0.0, ts)[0], step_call=True)
    # Calls in the stepping state, each on a fresh pair (instance, reference).
    probes = _illegal_probes(run)
    for what, probe, opts in probes:
        inst, ref = run.new(name="probe"), run.new(name="ref")
        run.check(inst, inst.start(), "initialization")
        run.check(ref, ref.start(), "initialization")
        k = int(run.rng.integers(0, 4))
        warm = _plan(run, k, grid=True)
        _drive(run, inst, 0.0, warm)
        _drive(run, ref, 0.0, warm)
        inst.t = ref.t = k * ts
        _expect_refusal(run, inst, ref, what, probe, step_call=bool(opts.get("step")))
        inst.close()
        ref.close()
        run.instances.clear()


_EPISODES: dict[str, Callable[[_Run, int], None]] = {
    "random": _episode_random, "state": _episode_state, "clock": _episode_clock,
    "reset": _episode_reset, "pair": _episode_pair, "illegal": _episode_illegal,
}


def run_episode(info: FmuInfo, other: FmuInfo | None, kind: str, seed: int,
                n_steps: int = 400) -> Episode:
    """Run one episode in this process (the worker calls this)."""
    ep = Episode(kind)
    run = _Run(info, np.random.default_rng(seed), ep, other)
    try:
        _EPISODES[kind](run, n_steps)
    except FatalStop as exc:
        ep.fail("fatal", str(exc))
        ep.fatal = True
        return ep  # the FMU's instances must not be called again, not even freed
    except Exception:
        ep.fail("host_exception", traceback.format_exc(limit=3).strip().splitlines()[-1])
    run.close()
    return ep


def memory_per_cycle(info: FmuInfo, cycles: int) -> tuple[float, float]:
    """Memory growth per instantiate/initialize/step/terminate/free cycle, in kB.

    Returns (Python heap growth measured with ``tracemalloc``, RSS growth).  One instance stays
    alive meanwhile, so the FMU's shared library is not unloaded and reloaded every cycle.
    """
    import tracemalloc

    def cycle() -> None:
        inst = Instance(info, "cycle")
        inst.start()
        inst.call("doStep", 0.0, info.ts)
        inst.close()

    keeper = Instance(info, "keeper")
    try:
        for _ in range(min(30, cycles)):
            cycle()
        gc.collect()
        rss0 = _rss_kb()
        for _ in range(cycles):
            cycle()
        gc.collect()
        rss = (_rss_kb() - rss0) / cycles
        tracemalloc.start()  # a second pass: tracing costs memory itself
        heap0 = tracemalloc.get_traced_memory()[0]
        for _ in range(cycles):
            cycle()
        gc.collect()
        heap = (tracemalloc.get_traced_memory()[0] - heap0) / 1024 / cycles
        tracemalloc.stop()
    finally:
        keeper.close()
    return heap, rss


def _rss_kb() -> int:
    with open("/proc/self/status", encoding="ascii") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


# -- the worker processes -------------------------------------------------------------------------


def _worker(conn: Any, info: FmuInfo, other: FmuInfo | None) -> None:
    import warnings

    # numpy inside a pythonfmu FMU warns on overflow into this (the host's) stderr.
    warnings.simplefilter("ignore", RuntimeWarning)
    while True:
        task = conn.recv()
        if task is None:
            break
        if task[0] == "memory":
            conn.send(("memory", memory_per_cycle(info, int(task[1]))))
            continue
        kind, seed, n_steps = task
        ep = run_episode(info, other, kind, seed, n_steps)
        conn.send(("episode", ep))
    conn.close()


class _Worker:
    def __init__(self, info: FmuInfo, other: FmuInfo | None) -> None:
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker, args=(child, info, other), daemon=True)
        self.proc.start()
        child.close()

    def ask(self, task: Any, timeout: float) -> tuple[str, Any]:
        """Send a task; return ('ok', answer), ('hang', None) or ('crash', exitcode)."""
        try:
            self.conn.send(task)
            if not self.conn.poll(timeout):
                self.kill()
                return "hang", None
            return "ok", self.conn.recv()[1]
        except (EOFError, OSError, BrokenPipeError):
            self.proc.join(5)
            return "crash", self.proc.exitcode

    def kill(self) -> None:
        if self.proc.is_alive():
            self.proc.kill()
        self.proc.join(5)

    def stop(self) -> int | None:
        with contextlib.suppress(Exception):
            self.conn.send(None)
        self.proc.join(30)
        if self.proc.is_alive():
            self.kill()
        return self.proc.exitcode


@dataclass
class FmuReport:
    """Summary of the suite for one FMU."""

    path: str
    runtime: str
    episodes: int = 0
    calls: int = 0
    counts: Counter[str] = field(default_factory=Counter)
    violations: list[str] = field(default_factory=list)
    memory_kb_per_cycle: float | None = None
    rss_kb_per_cycle: float | None = None
    exit_codes: Counter[str] = field(default_factory=Counter)

    VIOLATIONS = ("crash", "hang", "fatal", "nan_after_ok", "state_mismatch", "reset_mismatch",
                  "clock_mismatch", "interleave_mismatch", "illegal_accepted", "illegal_status",
                  "illegal_silent", "illegal_changed_state", "host_exception", "memory")

    @property
    def n_violations(self) -> int:
        return sum(self.counts[c] for c in self.VIOLATIONS)

    def to_dict(self) -> dict[str, Any]:
        return {
            "fmu": self.path, "runtime": self.runtime, "episodes": self.episodes,
            "calls": self.calls, "violations": self.n_violations,
            "counts": dict(sorted(self.counts.items())), "examples": self.violations[:20],
            "memory_kb_per_cycle": self.memory_kb_per_cycle,
            "rss_kb_per_cycle": self.rss_kb_per_cycle,
            "worker_exit_codes": dict(self.exit_codes),
        }


def run_suite(
    fmus: list[str],
    *,
    episodes: int = 300,
    seed: int = 0,
    steps: int = 400,
    cycles: int = 500,
    timeout: float = 120.0,
    per_process: int = 10,
    kinds: tuple[str, ...] = KINDS,
    progress: Callable[[str], None] | None = None,
) -> list[FmuReport]:
    """Run the suite on each FMU; the next FMU in the list is the partner of ``pair`` episodes.

    Parameters
    ----------
    fmus : list of str
        FMU paths.
    episodes : int
        Episodes per FMU (kinds taken in turn from ``kinds``).
    seed : int
        Base seed; episode ``i`` of FMU ``j`` uses ``seed * 1_000_003 + 1000 j + i``.
    steps : int
        ``doStep`` calls per episode (about).
    cycles : int
        Instantiate/free cycles for the memory check (0 skips it).
    timeout : float
        Seconds an episode may take before it counts as a hang.
    per_process : int
        Episodes run by one worker process before a fresh one starts (1: one process each).
    kinds : tuple of str
        Episode kinds to cycle through.
    progress : callable, optional
        Called with a short line after every episode.

    Returns
    -------
    list of FmuReport
    """
    with tempfile.TemporaryDirectory(prefix="ebs-conformance-") as tmp:
        infos = [load_info(p, _extract(p, Path(tmp) / f"fmu{j}")) for j, p in enumerate(fmus)]
        reports = []
        for j, info in enumerate(infos):
            other = infos[(j + 1) % len(infos)] if len(infos) > 1 else None
            reports.append(_run_one(info, other, j, episodes=episodes, seed=seed, steps=steps,
                                    cycles=cycles, timeout=timeout, per_process=per_process,
                                    kinds=kinds, progress=progress))
    return reports


def _extract(path: str, target: Path) -> str:
    from fmpy import extract

    return str(extract(path, unzipdir=str(target)))


def _run_one(info: FmuInfo, other: FmuInfo | None, j: int, *, episodes: int, seed: int,
             steps: int, cycles: int, timeout: float, per_process: int,
             kinds: tuple[str, ...], progress: Callable[[str], None] | None) -> FmuReport:
    rep = FmuReport(info.path, "pythonfmu" if info.pythonfmu else "native")
    worker: _Worker | None = None
    used = 0
    for i in range(episodes):
        if worker is None or used >= per_process:
            if worker is not None:
                rep.exit_codes[str(worker.stop())] += 1
            worker, used = _Worker(info, other), 0
        kind = kinds[i % len(kinds)]
        ep_seed = seed * 1_000_003 + 1000 * j + i
        outcome, answer = worker.ask((kind, ep_seed, steps), timeout)
        used += 1
        rep.episodes += 1
        if outcome == "ok":
            rep.calls += answer.calls
            rep.counts.update(answer.counts)
            rep.violations.extend(f"episode {i} ({kind}, seed {ep_seed}) {v}"
                                  for v in answer.violations)
            if answer.fatal:  # the worker's FMU state is corrupt: start a fresh process
                worker.kill()
                worker = None
        else:
            rep.counts[outcome] += 1
            rep.violations.append(f"episode {i} ({kind}, seed {ep_seed}): {outcome}"
                                  + (f" (exit code {answer})" if outcome == "crash" else ""))
            worker = None
        if progress is not None:
            progress(f"{Path(info.path).name}: episode {i + 1}/{episodes} {kind}: {outcome}")
    if worker is not None:
        rep.exit_codes[str(worker.stop())] += 1
    if cycles > 0:
        worker = _Worker(info, other)
        outcome, answer = worker.ask(("memory", cycles), timeout + cycles)
        if outcome == "ok":
            heap, rss = answer
            rep.memory_kb_per_cycle, rep.rss_kb_per_cycle = float(heap), float(rss)
            if heap > MEMORY_LIMIT_KB:
                rep.counts["memory"] += 1
                rep.violations.append(f"memory: Python heap grows {heap:.2f} kB per cycle over "
                                      f"{cycles} cycles (limit {MEMORY_LIMIT_KB} kB)")
            rep.exit_codes[str(worker.stop())] += 1
        else:
            rep.counts[outcome] += 1
            rep.violations.append(f"memory cycles: {outcome}")
    return rep


def format_report(rep: FmuReport) -> str:
    """Human-readable summary of one FMU."""
    lines = [f"{rep.path} ({rep.runtime}): {rep.episodes} episodes, {rep.calls} checked calls, "
             f"{rep.n_violations} violations"]
    shown = [*FmuReport.VIOLATIONS]
    lines.append("  " + ", ".join(f"{c} {rep.counts[c]}" for c in shown))
    info = {k: v for k, v in sorted(rep.counts.items()) if k not in shown}
    if info:
        lines.append("  answers: " + ", ".join(f"{k} {v}" for k, v in info.items()))
    if rep.memory_kb_per_cycle is not None:
        lines.append(f"  memory per instantiate/free cycle: Python heap "
                     f"{rep.memory_kb_per_cycle:.2f} kB, RSS {rep.rss_kb_per_cycle:.2f} kB")
    if rep.exit_codes:
        lines.append("  worker exit codes: "
                     + ", ".join(f"{k}: {v}" for k, v in sorted(rep.exit_codes.items())))
    lines.extend(f"  ! {v}" for v in rep.violations[:10])
    return "\n".join(lines)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """Options of the suite (shared by ``python -m`` and the ``conformance`` subcommand)."""
    ap.add_argument("fmus", nargs="+", metavar="FMU", help="FMU files to check")
    ap.add_argument("--episodes", type=int, default=300, help="episodes per FMU (default 300)")
    ap.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    ap.add_argument("--steps", type=int, default=400, help="doStep calls per episode (400)")
    ap.add_argument("--cycles", type=int, default=500,
                    help="instantiate/free cycles of the memory check (default 500; 0 skips)")
    ap.add_argument("--timeout", type=float, default=120.0,
                    help="seconds before an episode counts as a hang (default 120)")
    ap.add_argument("--per-process", type=int, default=10,
                    help="episodes per worker process (default 10; 1 isolates every episode)")
    ap.add_argument("--json", metavar="FILE", help="also write the reports as JSON")


def check_arguments(args: argparse.Namespace) -> str | None:
    """Return a one-line error for bad arguments, else None."""
    for p in args.fmus:
        if not Path(p).is_file():
            return f"{p}: no such FMU file"
    for name in ("episodes", "steps", "per_process"):
        if getattr(args, name) < 1:
            return f"--{name.replace('_', '-')} must be at least 1"
    if args.cycles < 0 or not args.timeout > 0:
        return "--cycles must be >= 0 and --timeout > 0"
    return None


def run_cli(args: argparse.Namespace) -> int:
    """Run the suite from parsed arguments; print the summary; return the exit code."""
    error = check_arguments(args)
    if error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    try:
        reports = run_suite([str(p) for p in args.fmus], episodes=args.episodes,
                            seed=args.seed, steps=args.steps, cycles=args.cycles,
                            timeout=args.timeout, per_process=args.per_process)
    except Exception as exc:  # an unreadable FMU
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for rep in reports:
        print(format_report(rep))
    if args.json:
        from .fileio import atomic_write_text

        atomic_write_text(Path(args.json),
                          json.dumps([r.to_dict() for r in reports], indent=1) + "\n")
    return 1 if any(r.n_violations for r in reports) else 0


def main(argv: list[str] | None = None) -> int:
    """``python -m ebs_surrogate.fmu_conformance``."""
    ap = argparse.ArgumentParser(prog="python -m ebs_surrogate.fmu_conformance",
                                 description=__doc__.splitlines()[0] if __doc__ else None)
    add_arguments(ap)
    return run_cli(ap.parse_args(argv))


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main())
