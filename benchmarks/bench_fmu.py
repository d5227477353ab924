"""Cost per step of the surrogate FMUs through fmpy's FMU2Slave, next to a trivial pythonfmu FMU.

What one *step* is, timed the same way for every FMU (all instantiated with fmpy's
``FMU2Slave``), in two ways:

``fmi2 calls`` (the target's measure)
    the three C functions ``fmi2SetReal`` (inputs), ``fmi2DoStep(t, Ts)`` and ``fmi2GetReal``
    (outputs) of the FMU2Slave's library, value references and value buffers preallocated as
    ctypes arrays, every argument passed as a ctypes object (bound once,
    :meth:`ebs_surrogate.fmu.host.RealCalls.bound`) and each returned status checked -- how the
    closed-loop harness steps an FMU plant;
``fmpy list API``
    FMU2Slave's ``setReal(list)`` + ``doStep`` + ``getReal(list)``, which build ctypes arrays
    from Python lists and go through fmpy's Python wrappers at every call.

Time is accumulated ``t += Ts`` (as C masters do).  The trivial FMU copies one input to one
output, so its cost is pythonfmu's own per-call overhead.  The FMUs take turns block by block
(``--rounds``), so a shared, loaded machine slows them alike; each figure is the median over
the blocks.  Each surrogate is exported with the pythonfmu runtime and with the native C
runtime (``--runtime native``); the ratio pythonfmu / native per step is printed for both
measures (target: native >= 10x cheaper per step with ``fmi2 calls``; the native FMU met it
against the numpy evaluation, about 100 us a step; since small models run as straight-line
Python, pythonfmu costs about 30 us and the ratio is 6-7x, the native FMU unchanged).

Usage::

    python benchmarks/bench_fmu.py [--steps 20000] [--rounds 40] [--actuator-mfs 1,3,1,1,1]
"""

from __future__ import annotations

import argparse
import math
import shutil
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from pythonfmu import FmuBuilder

from ebs_surrogate.fmu.export import export_model_fmu
from ebs_surrogate.fmu.host import RealCalls, instantiate_slave
from ebs_surrogate.identification.modelfile import save_model
from ebs_surrogate.runtime import canfis, narx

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
    # A model file (version 3) needs an ARX baseline and an output range: a one-rule ARX with
    # zero consequents, and a range wide enough that the output guard never acts.
    arx = canfis.CanfisParams((1,) * d, tuple(np.zeros(1) for _ in range(d)),
                              tuple(np.full(1, math.log(10.0)) for _ in range(d)),
                              np.zeros((1, d + 1, m)))
    return narx.NarxModel(name, st, params, TS, np.full(d, -5.0), np.full(d, 5.0), np.zeros(m),
                          output_lower=np.full(m, -1e3), output_upper=np.full(m, 1e3), arx=arx)


def _actuator_terms(n_terms: int) -> list[tuple[str, int]]:
    base = [("plunger_cmd", 1), ("plunger_cmd", 2), ("actuator_pressure", 1),
            ("actuator_pressure", 2), ("actuator_volume", 1), ("actuator_volume", 2)]
    if n_terms > len(base):
        raise SystemExit(f"--actuator-mfs: at most {len(base)} terms")
    return base[:n_terms]


class _Stepper:
    """One initialised FMU instance that times blocks of steps (see the module docstring)."""

    def __init__(self, fmu: Path, inputs: list[str], outputs: list[str]) -> None:
        md = read_model_description(str(fmu))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        self.unzip = extract(str(fmu))
        self.slave = instantiate_slave(self.unzip, md.guid, md.coSimulation.modelIdentifier,
                                       instance_name="bench")
        self.slave.setupExperiment(startTime=0.0)
        self.slave.enterInitializationMode()
        self.slave.exitInitializationMode()
        self.in_vrs = [vr[n] for n in inputs]
        self.out_vrs = [vr[n] for n in outputs]
        self.calls = RealCalls(self.slave, self.in_vrs, self.out_vrs)
        self.t = 0.0
        self.k = 0

    def _values(self, steps: int) -> list[float]:
        return [0.3 + 0.1 * math.sin((self.k + k) * 1e-2) for k in range(steps)]

    def block_calls(self, steps: int) -> float:
        """Seconds for ``steps`` steps through the C functions with preallocated arrays."""
        calls = self.calls
        set_inputs, do_step, get_outputs, _ = calls.bound()
        u, n_in, t_c = calls.u, calls.n_in, calls.t
        calls.h.value = TS
        values = self._values(steps)
        t = self.t
        t0 = time.perf_counter()
        for k in range(steps):
            for i in range(n_in):
                u[i] = values[k]
            if set_inputs() > 1:
                raise SystemExit("fmi2SetReal failed")
            t_c.value = t
            if do_step() > 1:
                raise SystemExit("fmi2DoStep failed")
            if get_outputs() > 1:
                raise SystemExit("fmi2GetReal failed")
            t += TS
        elapsed = time.perf_counter() - t0
        self.t, self.k = t, self.k + steps
        return elapsed

    def block_lists(self, steps: int) -> float:
        """Seconds for ``steps`` steps through fmpy's ``setReal``/``doStep``/``getReal``."""
        set_real, do_step, get_real = self.slave.setReal, self.slave.doStep, self.slave.getReal
        in_vrs, out_vrs = self.in_vrs, self.out_vrs
        values = [[v] * len(in_vrs) for v in self._values(steps)]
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
        shutil.rmtree(self.unzip, ignore_errors=True)


MODES = ("fmi2 calls", "fmpy list API")


def _time_interleaved(rows: list[tuple[str, Path, list[str], list[str]]], steps: int,
                      rounds: int) -> dict[str, list[float]]:
    """µs per step of each FMU in each mode: the median over ``rounds`` blocks, taking turns.

    Taking turns block by block (FMUs and modes) exposes every FMU to the same machine load, so
    the ratios stay meaningful on a shared machine even when the absolute times drift.
    """
    steppers = [_Stepper(f, i, o) for _, f, i, o in rows]
    block = max(steps // rounds, 100)
    times: dict[str, list[list[float]]] = {m: [[] for _ in steppers] for m in MODES}
    try:
        for _ in range(rounds):
            for j, st in enumerate(steppers):
                times[MODES[0]][j].append(st.block_calls(block) / block * 1e6)
                times[MODES[1]][j].append(st.block_lists(block) / block * 1e6)
    finally:
        for st in steppers:
            st.close()
    return {m: [float(np.median(ts)) for ts in times[m]] for m in MODES}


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
        us = _time_interleaved(rows, args.steps, args.rounds)
    labels = [r[0] for r in rows]
    print(f"us per step: setReal + doStep(t, {TS:g}) + getReal, median of {args.rounds} "
          "interleaved blocks of each FMU and mode; every FMU instantiated with fmpy FMU2Slave")
    print("  fmi2 calls    = FMU2Slave's C functions fmi2SetReal/fmi2DoStep/fmi2GetReal, "
          "preallocated ctypes arrays, status checked (as the harness steps)")
    print("  fmpy list API = FMU2Slave.setReal(list)/doStep/getReal(list)")
    print(f"{'FMU':36s} {MODES[0]:>12s} {'/trivial':>9s} {MODES[1]:>14s} {'/trivial':>9s}")
    base = [us[m][0] for m in MODES]
    for j, label in enumerate(labels):
        a_, b_ = us[MODES[0]][j], us[MODES[1]][j]
        print(f"{label:36s} {a_:12.2f} {a_ / base[0]:9.2f} {b_:14.2f} {b_ / base[1]:9.2f}")
    for py_label, native_label in pairs:
        i, j = labels.index(py_label), labels.index(native_label)
        gains = [us[m][i] / us[m][j] for m in MODES]
        print(f"{native_label}: {gains[0]:.1f}x cheaper per step than pythonfmu with fmi2 calls "
              f"(target >= 10x: {'yes' if gains[0] >= 10 else 'NO'}); {gains[1]:.1f}x with the "
              "fmpy list API")


if __name__ == "__main__":
    main()
