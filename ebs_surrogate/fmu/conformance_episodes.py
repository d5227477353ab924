"""The legal episodes of the conformance suite: random sequences, state, clock, reset, pairs.

See :mod:`.conformance` for what each kind checks.
"""

from __future__ import annotations

import contextlib
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .conformance_host import (
    DISCARD,
    ERROR,
    FATAL,
    HOSTILE,
    STATUS,
    WARNING,
    FatalStop,
    FmuInfo,
    Instance,
    Var,
)

__all__ = [
    "Episode", "Run", "drive", "make_plan", "time_of", "expect_refusal",
    "episode_random", "episode_state", "episode_clock", "episode_reset", "episode_pair",
    "partner",
]


# -- episodes -------------------------------------------------------------------------------------


@dataclass
class Episode:
    """Outcome of one episode."""

    kind: str
    calls: int = 0
    violations: list[str] = field(default_factory=list)
    counts: Counter[str] = field(default_factory=Counter)
    fatal: bool = False
    #: ``doStep`` calls of the FMU under test that returned OK or Warning
    steps_ok: int = 0

    def fail(self, category: str, detail: str) -> None:
        """Count a violation of ``category``; the first five are kept as examples."""
        self.counts[category] += 1
        if len(self.violations) < 5:
            self.violations.append(f"{category}: {detail}")


class Run:
    """Shared machinery of the episodes of one FMU."""

    def __init__(self, info: FmuInfo, rng: np.random.Generator, ep: Episode,
                 other: FmuInfo | None) -> None:
        self.info, self.rng, self.ep, self.other = info, rng, ep, other
        self.inputs = info.of("input", "Real")
        self.params = info.of("parameter", "Real") + info.of("parameter", "Boolean")
        self.instances: list[Instance] = []

    def new(self, info: FmuInfo | None = None, name: str = "conf") -> Instance:
        """A new instance of the FMU under test (or of ``info``), closed by :meth:`close`."""
        inst = Instance(info or self.info, name)
        self.instances.append(inst)
        return inst

    def close(self) -> None:
        """Close every instance of the episode, whatever each answers."""
        for inst in self.instances:
            with contextlib.suppress(Exception):
                inst.close()

    def check(self, inst: Instance, status: int, what: str) -> int:
        """Count a checked call ``what`` and return its ``status``; fmi2Fatal is a violation."""
        self.ep.calls += 1
        if status == FATAL:
            self.ep.fail("fatal", what)
        return status

    def random_params(self) -> dict[str, Any]:
        """Random values for about half the parameters: Booleans at random, Reals their start
        value times a normal factor of mean 1 and deviation 0.1."""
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
        """A random finite value of input ``var``: its start value moved by up to 0.1, 1 or 10
        times its scale (the start value's magnitude, at least 1)."""
        scale = max(abs(var.start), 1.0)
        return float(var.start + scale * self.rng.choice([0.1, 1.0, 10.0])
                     * self.rng.uniform(-1.0, 1.0))

    def step_size(self) -> float:
        """A random communication step: mostly the sample time or a whole multiple of it,
        else a tiny fraction, an odd multiple (0.1 to 3.7) or a large one (50 to 500) of it."""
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
        if st == DISCARD:
            self.status_after_discard(inst, t, h)
        if st > WARNING:
            self.ep.counts[f"doStep {STATUS.get(st, st)}"] += 1
            return st, []
        self.ep.steps_ok += 1
        gst, y = inst.outputs()
        self.check(inst, gst, "getReal(outputs)")
        bad = [v for v in y if not math.isfinite(v)]
        if bad:
            self.ep.fail("nan_after_ok", f"doStep({t!r}, {h!r}) returned OK, outputs {y}")
        return st, y

    def status_after_discard(self, inst: Instance, t: float, h: float) -> None:
        """What a master asks after a discarded step (FMI 2.0.5, 4.2.3, as fmpy's
        ``simulate_fmu`` does): ``fmi2Terminated`` and ``fmi2LastSuccessfulTime`` must be
        answered; the last successful time is the start of the discarded step."""
        from fmpy.fmi2 import fmi2LastSuccessfulTime, fmi2Terminated

        for kind, name in ((fmi2Terminated, "fmi2Terminated"),
                           (fmi2LastSuccessfulTime, "fmi2LastSuccessfulTime")):
            getter = "getBooleanStatus" if kind == fmi2Terminated else "getRealStatus"
            st, value = inst.call(getter, kind)
            if st > WARNING:
                self.ep.fail("status_after_discard",
                             f"after doStep({t!r}, {h!r}) returned Discard, {getter}({name}) "
                             f"returned {STATUS.get(st, st)}")
            elif kind == fmi2LastSuccessfulTime and not abs(float(value) - t) <= 1e-9 * (
                    1.0 + abs(t)):
                self.ep.fail("status_after_discard",
                             f"after doStep({t!r}, {h!r}) returned Discard, "
                             f"fmi2LastSuccessfulTime is {value!r}, not the step's start")

    def set_inputs(self, inst: Instance, values: list[float]) -> None:
        """setReal of every Real input of ``inst`` (checked); nothing without inputs."""
        if self.inputs:
            st = inst.call("setReal", [v.vr for v in self.inputs], values)[0]
            self.check(inst, st, "setReal(inputs)")


def episode_random(run: Run, n_steps: int) -> None:
    """Random parameters, inputs and step sizes, now and then a hostile (non-finite) input; a
    step refused with Error is followed by a reset, one discarded by a reset or by legal inputs
    (after a non-finite input, a step must then go through within two samples)."""
    inst = run.new()
    t0 = float(run.rng.choice([0.0, 0.0, 1.5, 100.0 * run.info.ts]))
    params = run.random_params()
    run.check(inst, inst.start(t0, params), "initialization")
    t = t0
    if run.inputs and run.rng.random() < 0.25:
        t += probe_latch(run, inst, t)
    going = True  # the last step went through (or the instance is fresh)
    not_finite = False  # a non-finite input is in force
    for _ in range(n_steps):
        hostile = run.rng.random() < 0.04
        values = [run.legal_input(v) for v in run.inputs]
        if hostile and values:
            values[int(run.rng.integers(len(values)))] = float(run.rng.choice(HOSTILE))
        if run.rng.random() < 0.3 or hostile:
            run.set_inputs(inst, values)
            not_finite = not all(math.isfinite(v) for v in values)
        h = run.step_size()
        st, _ = run.step_checked(inst, t, h)
        if st <= WARNING:
            t += h
        elif st >= ERROR or run.rng.random() < 0.5:
            run.check(inst, inst.call("reset")[0], "reset")
            run.check(inst, inst.start(t0, params), "initialization after reset")
            t = t0
            not_finite = False
        else:  # continue after a Discard with legal inputs
            run.set_inputs(inst, [v.start for v in run.inputs])
            if going and not_finite:
                t += retry_after_input_discard(run, inst, t)
            not_finite = False
        going = st <= WARNING


def retry_after_input_discard(run: Run, inst: Instance, t: float) -> float:
    """Step on with legal inputs after a step taken or refused while a non-finite input was in
    force: within two samples from ``t`` a step must go through (a refused step changes
    nothing, so a NaN must not stay latched and refuse every later step); the time advanced."""
    h = run.info.ts
    for _ in range(2):
        st, _ = run.step_checked(inst, t, h)
        if st <= WARNING:
            return h
    run.ep.fail("stuck_after_discard",
                f"doStep({t!r}, {h!r}) with legal inputs is still discarded after a step with "
                "a non-finite input")
    return 0.0


def probe_latch(run: Run, inst: Instance, t: float) -> float:
    """At the sample instant ``t``: a non-finite input and a step that ends before the next
    instant (what a host stepping at Ts/2 does), then legal inputs; the time advanced."""
    values = [v.start for v in run.inputs]
    values[int(run.rng.integers(len(values)))] = float(run.rng.choice(HOSTILE[:3]))
    run.set_inputs(inst, values)
    h = 0.5 * run.info.ts
    st, _ = run.step_checked(inst, t, h)
    run.set_inputs(inst, [v.start for v in run.inputs])
    done = h if st <= WARNING else 0.0
    return done + retry_after_input_discard(run, inst, t + done)


def drive(run: Run, inst: Instance, t: float, plan: list[tuple[list[float], float]]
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


def make_plan(run: Run, n: int, grid: bool = False) -> list[tuple[list[float], float]]:
    """``n`` steps for :func:`drive`: legal inputs and a step size, the sample time with
    ``grid``, else random (:meth:`Run.step_size`)."""
    return [([run.legal_input(v) for v in run.inputs], run.info.ts if grid else run.step_size())
            for _ in range(n)]


def episode_state(run: Run, n_steps: int) -> None:
    """getFMUstate, then setFMUstate: the steps after it must repeat exactly, also in a second
    instance given the state serialized and deserialized (skipped without FMU state)."""
    if not run.info.can_state:
        run.ep.counts["skipped (no FMU state)"] += 1
        return
    a = run.new(name="a")
    run.check(a, a.start(), "initialization")
    prefix = make_plan(run, n_steps // 2)
    done = drive(run, a, 0.0, prefix)
    t = sum(h for (_, h), (st, _) in zip(prefix, done, strict=True) if st <= WARNING)
    st, state = a.call("getFMUstate")
    if run.check(a, st, "getFMUstate") > WARNING:
        return
    tail = make_plan(run, n_steps // 2)
    first = drive(run, a, t, tail)
    run.check(a, a.call("setFMUstate", state)[0], "setFMUstate")
    again = drive(run, a, t, tail)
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
        if drive(run, b, t, tail) != first:
            run.ep.fail("state_mismatch", "redo in a second instance after deserialize differs")
        b.call("freeFMUstate", restored)
    a.call("freeFMUstate", state)


def episode_clock(run: Run, n_steps: int) -> None:
    """Accumulated and integer-indexed step times must give the same answers, and a step
    past the stop time must be refused."""
    ts = run.info.ts
    h = ts * float(run.rng.choice([1.0, 1.0, 0.5, 0.25, 0.1, 2.0, 10.0, 0.3, 1.7]))
    t0 = float(run.rng.choice([0.0, 1.5, 11.0, 1000.0, 2e5, -2e5]))
    n_steps *= 5  # cheap steps; drift needs many of them
    a, b = run.new(name="acc"), run.new(name="idx")
    stop = t0 + n_steps * h  # the last step ends there (accumulated: within its drift)
    run.check(a, a.start(t0, stop=stop), "initialization")
    run.check(b, b.start(t0, stop=stop), "initialization")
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
                        f"{STATUS.get(sa)} {ya}, integer-indexed {STATUS.get(sb)} {yb}")
            return
        if sa > WARNING:
            return
    # FMI 2.0.5, 2.1.6: computing past the stop time is an error (pythonfmu: a refused step).

    def past(t: float) -> Callable[[Instance], int]:
        return lambda i: i.call("doStep", t, max(h, ts))[0]

    for inst, t in ((a, t_acc), (b, t0 + n_steps * h)):
        expect_refusal(run, inst, None, f"doStep past the stop time {stop!r}", past(t),
                       step_call=True)


def episode_reset(run: Run, n_steps: int) -> None:
    """An instance reset and initialized again must answer as a fresh one does."""
    a = run.new(name="a")
    run.check(a, a.start(), "initialization")
    drive(run, a, 0.0, make_plan(run, n_steps // 3))
    run.check(a, a.call("reset")[0], "reset")
    t0 = float(run.rng.choice([0.0, 2.0]))
    params = run.random_params()
    run.check(a, a.start(t0, params), "initialization after reset")
    plan = make_plan(run, n_steps // 2)
    y_reset = [a.outputs()] + drive(run, a, t0, plan)
    b = run.new(name="fresh")
    run.check(b, b.start(t0, params), "initialization")
    y_fresh = [b.outputs()] + drive(run, b, t0, plan)
    if y_reset != y_fresh:
        run.ep.fail("reset_mismatch", "a reset instance differs from a fresh one")


def episode_pair(run: Run, n_steps: int) -> None:
    """Two instances stepped in turn (and the partner FMU between them) must answer as one
    alone does; a state of the partner FMU must be refused."""
    plan = make_plan(run, n_steps // 2)
    solo = run.new(name="solo")
    run.check(solo, solo.start(), "initialization")
    y_solo = drive(run, solo, 0.0, plan)
    a1, a2 = run.new(name="a1"), run.new(name="a2")
    for inst in (a1, a2):
        run.check(inst, inst.start(), "initialization")
    other = partner(run)
    o_inputs = run.other.of("input", "Real") if run.other else []
    ys: dict[str, list[Any]] = {"a1": [], "a2": []}
    t1 = t2 = to = 0.0
    for values, h in plan:  # interleaved: a1, other, a2
        run.set_inputs(a1, values)
        ys["a1"].append(run.step_checked(a1, t1, h))
        if other is not None and run.other is not None:
            # The partner's own answers are its report's, not this FMU's: here only its calls
            # in between count, through the solo comparison of a1 and a2.
            try:
                if o_inputs:
                    other.call("setReal", [v.vr for v in o_inputs], [v.start for v in o_inputs])
                other.call("doStep", to, run.other.ts)
            except FatalStop:
                run.ep.counts[PARTNER_FATAL] += 1
                other = None
            to += run.other.ts
        run.set_inputs(a2, values)
        ys["a2"].append(run.step_checked(a2, t2, h))
        t1 += h
        t2 += h
    for key in ("a1", "a2"):
        if ys[key] != y_solo:
            run.ep.fail("interleave_mismatch", f"instance {key} interleaved differs from solo")
    if other is None or not (run.info.can_state and run.info.can_serialize):
        return
    if run.other is not None and run.other.guid == run.info.guid:
        # A copy of the same model: its state is this FMU's to restore, not a foreign one.
        run.ep.counts[PARTNER_SAME_MODEL] += 1
        return
    # A state of another FMU must be refused and change nothing.
    try:
        st, blob = other.serialized_state()
    except FatalStop:
        run.ep.counts[PARTNER_FATAL] += 1
        return
    if st > WARNING:
        return
    ref = run.new(name="ref")
    run.check(ref, ref.start(), "initialization")
    target = run.new(name="target")
    run.check(target, target.start(), "initialization")
    expect_refusal(run, target, ref, "setFMUstate(state of another FMU)",
                   lambda inst: inst.set_serialized_state(blob))


#: Count (not a violation of the FMU under test) of a partner FMU that answered fmi2Fatal.
PARTNER_FATAL = "pair: partner FMU returned Fatal (in its own report)"

#: Count of pair episodes whose partner has this FMU's GUID (a copy of the same model), so the
#: refusal of a foreign state is not checked.
PARTNER_SAME_MODEL = "pair: partner FMU is the same model (same GUID), foreign state not checked"


def partner(run: Run) -> Instance | None:
    """An initialised instance of the next FMU of the command line for a ``pair`` episode.

    Parameters
    ----------
    run : Run
        The episode's machinery (``run.other`` is the partner's description).

    Returns
    -------
    Instance or None
        None when there is no partner, or it cannot be instantiated or initialised: that is a
        finding of the partner's own report, counted here only as an answer.
    """
    if run.other is None:
        return None
    try:
        other = run.new(run.other, name="other")
        if other.start() <= WARNING:
            return other
        run.ep.counts["pair: partner FMU did not initialise (in its own report)"] += 1
    except FatalStop:
        run.ep.counts[PARTNER_FATAL] += 1
    except Exception:
        run.ep.counts["pair: partner FMU could not be instantiated (in its own report)"] += 1
    return None


def time_of(inst: Instance) -> float:
    """The time the host has stepped ``inst`` to."""
    return inst.t


def expect_refusal(run: Run, inst: Instance, ref: Instance | None, what: str,
                    probe: Callable[[Instance], int], *, step_call: bool = False) -> int:
    """Run ``probe`` on ``inst``; it must be refused; under leniency nothing may change.

    Returns the status of the probe.
    """
    mark = len(inst.messages)
    status = run.check(inst, probe(inst), what)
    run.ep.counts["illegal calls"] += 1
    if status in (DISCARD, ERROR):
        if not step_call and not run.info.pythonfmu and status != ERROR:
            run.ep.fail("illegal_status", f"{what}: {STATUS[status]}, expected Error")
        return status
    # OK or Warning: only acceptable where pythonfmu cannot return anything else.
    if step_call or not run.info.pythonfmu:
        run.ep.fail("illegal_accepted", f"{what} returned {STATUS[status]}")
        return status
    if ref is not None:
        plan = make_plan(run, 5, grid=True)
        t = time_of(inst)
        if drive(run, inst, t, plan) != drive(run, ref, t, plan):
            run.ep.fail("illegal_changed_state", f"{what} changed the instance")
    # Messages may reach the host with a later call, so look up to the end of the steps above.
    if inst.errors_since(mark) == 0:
        run.ep.fail("illegal_silent", f"{what} returned OK without logging an error")
    return status
