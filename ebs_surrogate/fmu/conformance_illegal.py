"""The ``illegal`` episode of the conformance suite: calls in the wrong state or with bad
arguments must be refused, or (pythonfmu) logged, answered with a defined value and ignored.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from .conformance_episodes import Run, drive, expect_refusal, make_plan, time_of
from .conformance_host import (
    DISCARD,
    WARNING,
    Instance,
)

__all__ = ["episode_illegal"]


def illegal_probes(run: Run) -> list[tuple[str, Callable[[Instance], int], dict[str, Any]]]:
    """The illegal calls tried in the stepping state: (what, probe returning its status,
    options; ``step`` marks a doStep)."""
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
        ("doStep(t, -Ts)", lambda i: i.call("doStep", time_of(i), -ts)[0], {"step": True}),
        ("doStep(t - 5 Ts, Ts) (backwards)",
         lambda i: i.call("doStep", time_of(i) - 5 * ts, ts)[0],
         {"step": True}),
        ("doStep(t + 5 Ts, Ts) (forward jump)",
         lambda i: i.call("doStep", time_of(i) + 5 * ts, ts)[0],
         {"step": True}),
        ("doStep(1e10, Ts)", lambda i: i.call("doStep", 1e10, ts)[0], {"step": True}),
        ("doStep(t, 1e7)", lambda i: i.call("doStep", time_of(i), 1e7)[0], {"step": True}),
        ("doStep(t, 1e300)", lambda i: i.call("doStep", time_of(i), 1e300)[0], {"step": True}),
        ("doStep(t, nan)", lambda i: i.call("doStep", time_of(i), math.nan)[0], {"step": True}),
        ("doStep(nan, Ts)", lambda i: i.call("doStep", math.nan, ts)[0], {"step": True}),
        ("doStep(t, inf)", lambda i: i.call("doStep", time_of(i), math.inf)[0], {"step": True}),
        ("getReal([0xFFFFFFFF])", lambda i: get_finite(run, i, [0xFFFFFFFF]), {}),
        (f"getReal([{free_vr}])", lambda i: get_finite(run, i, [free_vr]), {}),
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
        def truncated(i: Instance) -> int:
            st, blob = i.serialized_state()
            if st > WARNING:
                return st
            return i.set_serialized_state(blob[: len(blob) // 2])

        garbage = bytes(range(256)) * 3
        probes.append(("deSerializeFMUstate(truncated bytes) + setFMUstate", truncated, {}))
        probes.append(("deSerializeFMUstate(garbage) + setFMUstate",
                       lambda i: i.set_serialized_state(garbage), {}))
    return probes


def get_finite(run: Run, inst: Instance, vrs: list[int]) -> int:
    """getReal of invalid references: if answered OK, the values must be finite."""
    st, vals = inst.call("getReal", vrs)
    if st <= WARNING and not all(math.isfinite(v) for v in vals):
        run.ep.fail("nan_after_ok", f"getReal({vrs}) returned OK with {vals}")
    return st


def episode_illegal(run: Run, n_steps: int) -> None:
    """doStep before initialization, in initialization mode and after terminate, and the
    :func:`illegal_probes` in the stepping state: each must be refused
    (:func:`~.conformance_episodes.expect_refusal`)."""
    ts = run.info.ts
    # Calls before/after the stepping state.
    inst = run.new(name="early")
    status = expect_refusal(run, inst, None, "doStep before initialization",
                             lambda i: i.call("doStep", 0.0, ts)[0], step_call=True)
    if status == DISCARD:  # after fmi2Error the instance is unusable (FMI 2.0, 2.1.3)
        run.check(inst, inst.start(), "initialization")
        ref = run.new(name="early-ref")
        run.check(ref, ref.start(), "initialization")
        plan = make_plan(run, 5, grid=True)
        if drive(run, inst, 0.0, plan) != drive(run, ref, 0.0, plan):
            run.ep.fail("illegal_changed_state",
                        "doStep before initialization advanced the FMU")
    inst = run.new(name="init")
    run.check(inst, inst.call("setupExperiment", None, 0.0)[0], "setupExperiment")
    run.check(inst, inst.call("enterInitializationMode")[0], "enterInitializationMode")
    expect_refusal(run, inst, None, "doStep in initialization mode",
                    lambda i: i.call("doStep", 0.0, ts)[0], step_call=True)
    inst = run.new(name="term")
    run.check(inst, inst.start(), "initialization")
    run.check(inst, inst.call("terminate")[0], "terminate")
    expect_refusal(run, inst, None, "doStep after terminate",
                    lambda i: i.call("doStep", 0.0, ts)[0], step_call=True)
    # Calls in the stepping state, each on a fresh pair (instance, reference).
    probes = illegal_probes(run)
    for what, probe, opts in probes:
        inst, ref = run.new(name="probe"), run.new(name="ref")
        run.check(inst, inst.start(), "initialization")
        run.check(ref, ref.start(), "initialization")
        k = int(run.rng.integers(0, 4))
        warm = make_plan(run, k, grid=True)
        drive(run, inst, 0.0, warm)
        drive(run, ref, 0.0, warm)
        inst.t = ref.t = k * ts
        expect_refusal(run, inst, ref, what, probe, step_call=bool(opts.get("step")))
        inst.close()
        ref.close()
        run.instances.clear()
