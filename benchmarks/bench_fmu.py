"""Cost per step of the surrogate FMUs through fmpy's FMU2Slave, next to a trivial pythonfmu FMU.

Each step is ``setReal`` (inputs) + ``doStep(t, Ts)`` + ``getReal`` (outputs), time accumulated
``t += Ts``.  The trivial FMU copies one input to one output, so its cost is pythonfmu's own
per-call overhead; the ratio shows what the CANFIS evaluation, the NARX bookkeeping and the FMI
checks of the slave add.  The FMUs take turns block by block (``--rounds``), so a shared,
loaded machine slows them alike.  Each surrogate is also exported with the native C runtime
(``--runtime native``), timed the same way, and compared with its pythonfmu FMU (target: native
>= 10x cheaper per step).

Usage::

    python benchmarks/bench_fmu.py [--steps 20000] [--rounds 40] [--actuator-mfs 1,3,1,1,1]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from pythonfmu import FmuBuilder

from ebs_surrogate import canfis, narx
from ebs_surrogate.fmu.export import export_model_fmu
from ebs_surrogate.modelfile import save_model

TS = 1e-3

TRIVIAL = textwrap.dedent(
    '''
    from pythonfmu import Fmi2Causality, Fmi2Slave, Real


    class BenchTrivialCopy(Fmi2Slave):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.u = 0.0
            self.y = 0.0
            self.register_variable(Real("u", causality=Fmi2Causality.input))
            self.register_variable(Real("y", causality=Fmi2Causality.output))

        def do_step(self, current_time, step_size):
            self.y = self.u
            return True
    '''
)


def _model(name: str, n_mfs: tuple[int, ...], inputs: tuple[str, ...], outputs: tuple[str, ...],
           terms: list[tuple[str, int]], seed: int) -> narx.NarxModel:
    rng = np.random.default_rng(seed)
    d, m, r = len(n_mfs), len(outputs), math.prod(n_mfs)
    params = canfis.CanfisParams(
        n_mfs,
        tuple(np.sort(rng.uniform(0.0, 1.0, n)) for n in n_mfs),
        tuple(np.full(n, math.log(0.4)) for n in n_mfs),
        rng.normal(size=(r, d + 1, m)) * 0.1,
    )
    st = narx.NarxStructure(inputs, outputs, tuple(narx.Term(s, lag) for s, lag in terms))
    return narx.NarxModel(name, st, params, TS, np.full(d, -5.0), np.full(d, 5.0), np.zeros(m))


def _actuator_terms(n_terms: int) -> list[tuple[str, int]]:
    base = [("plunger_cmd", 1), ("plunger_cmd", 2), ("actuator_pressure", 1),
            ("actuator_pressure", 2), ("actuator_volume", 1), ("actuator_volume", 2)]
    if n_terms > len(base):
        raise SystemExit(f"--actuator-mfs: at most {len(base)} terms")
    return base[:n_terms]


class _Stepper:
    """One initialised FMU instance that times blocks of ``setReal + doStep + getReal``."""

    def __init__(self, fmu: Path, inputs: list[str], outputs: list[str]) -> None:
        md = read_model_description(str(fmu))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        self.slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu)),
                               modelIdentifier=md.coSimulation.modelIdentifier,
                               instanceName="bench")
        self.slave.instantiate()
        self.slave.setupExperiment(startTime=0.0)
        self.slave.enterInitializationMode()
        self.slave.exitInitializationMode()
        self.in_vrs = [vr[n] for n in inputs]
        self.out_vrs = [vr[n] for n in outputs]
        self.t = 0.0
        self.k = 0

    def block(self, steps: int) -> float:
        """Seconds for ``steps`` steps (time accumulated ``t += Ts``, as C masters do)."""
        set_real, do_step, get_real = self.slave.setReal, self.slave.doStep, self.slave.getReal
        in_vrs, out_vrs = self.in_vrs, self.out_vrs
        values = [[0.3 + 0.1 * math.sin((self.k + k) * 1e-2)] * len(in_vrs)
                  for k in range(steps)]
        t = self.t
        t0 = time.perf_counter()
        for k in range(steps):
            set_real(in_vrs, values[k])
            do_step(t, TS)
            get_real(out_vrs)
            t += TS
        elapsed = time.perf_counter() - t0
        self.t, self.k = t, self.k + steps
        return elapsed

    def close(self) -> None:
        self.slave.terminate()
        self.slave.freeInstance()


def _time_interleaved(rows: list[tuple[str, Path, list[str], list[str]]], steps: int,
                      rounds: int) -> list[float]:
    """µs per step of each FMU: the median over ``rounds`` blocks, the FMUs taking turns.

    Taking turns block by block exposes every FMU to the same machine load, so the ratios stay
    meaningful on a shared machine even when the absolute times drift.
    """
    steppers = [_Stepper(f, i, o) for _, f, i, o in rows]
    block = max(steps // rounds, 100)
    times: list[list[float]] = [[] for _ in steppers]
    try:
        for _ in range(rounds):
            for j, st in enumerate(steppers):
                times[j].append(st.block(block) / block * 1e6)
    finally:
        for st in steppers:
            st.close()
    return [float(np.median(ts)) for ts in times]


def _time_raw_calls(fmu: Path, inputs: list[str], outputs: list[str], steps: int) -> float:
    """The same three calls made straight through ctypes (arrays built once): the C cost."""
    import ctypes

    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    slave = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(fmu)),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="raw")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    dll, comp = slave.dll, slave.component
    vr_in = (ctypes.c_uint * len(inputs))(*[vr[n] for n in inputs])
    vr_out = (ctypes.c_uint * len(outputs))(*[vr[n] for n in outputs])
    u = (ctypes.c_double * len(inputs))()
    y = (ctypes.c_double * len(outputs))()
    do_step = dll.fmi2DoStep
    do_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
    set_real, get_real = dll.fmi2SetReal, dll.fmi2GetReal
    n_in, n_out = len(inputs), len(outputs)
    t0 = time.perf_counter()
    t = 0.0
    for k in range(steps):
        u[0] = 0.3 + 0.1 * math.sin(k * 1e-2)
        set_real(comp, vr_in, n_in, u)
        if do_step(comp, t, TS, 1) != 0:
            raise SystemExit("raw doStep failed")
        get_real(comp, vr_out, n_out, y)
        t += TS
    elapsed = time.perf_counter() - t0
    slave.terminate()
    slave.freeInstance()
    return elapsed / steps * 1e6


def main(argv: list[str] | None = None) -> None:
    """Build the three FMUs, time them and print µs per step and ratios."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000, help="steps per FMU (default 20000)")
    ap.add_argument("--rounds", type=int, default=40,
                    help="blocks per FMU, taken in turns (default 40)")
    ap.add_argument("--actuator-mfs", default="1,3,1,1,1",
                    help="MFs per regressor of the actuator-like model (default 1,3,1,1,1)")
    args = ap.parse_args(argv)
    act_mfs = tuple(int(v) for v in args.actuator_mfs.split(","))
    paper = _model("bench_paper", (4, 4), ("pedal_travel", "mc_pressure"),
                   ("actuator_volume", "actuator_pressure"),
                   [("pedal_travel", 1), ("mc_pressure", 1)], seed=0)
    act = _model("bench_actuator", act_mfs, ("plunger_cmd",),
                 ("actuator_pressure", "actuator_volume"), _actuator_terms(len(act_mfs)), seed=1)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        script = tmp / "bench_trivial_copy.py"
        script.write_text(TRIVIAL)
        trivial = Path(FmuBuilder.build_FMU(script, dest=tmp / "trivial.fmu"))
        rows = [("trivial (copy u->y)", trivial, ["u"], ["y"])]
        pairs = []
        for model in (paper, act):
            path = save_model(model, tmp / f"{model.name}.json")
            label = f"{model.name} n={model.params.n_mfs}"
            io = (list(model.structure.inputs), list(model.structure.outputs))
            rows.append((label, export_model_fmu(path, tmp / f"{model.name}.fmu"), *io))
            native = export_model_fmu(path, tmp / f"{model.name}_native.fmu", runtime="native")
            rows.append((f"{label} native", native, *io))
            pairs.append((label, f"{label} native"))
        us_list = _time_interleaved(rows, args.steps, args.rounds)
        results = dict(zip([r[0] for r in rows], us_list, strict=True))
        raw = {label: _time_raw_calls(f, i, o, args.steps)
               for label, f, i, o in rows if label.endswith(" native")}
    base = results[rows[0][0]]
    print(f"{'FMU':36s} {'us/step':>9s} {'ratio':>7s}   (setReal + doStep + getReal, median of "
          f"{args.rounds} interleaved blocks; ratio to the trivial pythonfmu FMU)")
    for label, us in results.items():
        print(f"{label:36s} {us:9.2f} {us / base:7.2f}")
    for label, us in raw.items():
        print(f"{label + ' (raw ctypes calls)':36s} {us:9.2f} {us / base:7.2f}   (no fmpy wrapper:"
              " the cost left to the FMU itself)")
    for py_label, native_label in pairs:
        gain = results[py_label] / results[native_label]
        print(f"{native_label}: {gain:.1f}x cheaper per step than pythonfmu "
              f"(target >= 10x: {'yes' if gain >= 10 else 'NO'})")


if __name__ == "__main__":
    main()
