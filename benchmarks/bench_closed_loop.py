"""Wall time of a closed-loop scenario (default hold_50bar: 10 s at 1 kHz) through each plant path.

Usage::

    python benchmarks/bench_closed_loop.py [--model MODEL.json] [--repeat 5] [--scenario NAME]

One run is :func:`ebs_surrogate.closedloop.harness.run_closed_loop` with the nominal controller,
from the plant's reset to the last sample.  Set-up is not timed: building and instantiating the
plant, and designing the controller (python-control: ``design_pi`` with its margins and two
``c2d``), whose time is printed on its own line.  The paths take turns run by run
(``--repeat`` rounds), so a loaded machine slows them alike; each prints its best, median and
worst run, the real-time factor of the best and the median, and the process CPU time over the
wall time of the median run (below 1: the machine's other jobs took the core; above 1: another
thread of the process competed, e.g. spinning BLAS workers).  The load average is printed
before and after.

Paths timed: the physics plant in-process and as an FMU, and -- given a trained surrogate model
file -- the surrogate evaluated in-process (``narx.FreeRun``), as a pythonfmu FMU and as a
native (C) FMU.  Baseline measured in the same run: the native FMU stepped through fmpy's own
``setReal``/``doStep``/``getReal``/``getBoolean`` (lists), as a plain fmpy host would.  Then
where a native-surrogate sample goes, each part timed alone over the same samples (best of the
rounds): the controller on the recorded reference and measurement, the plant step on the
recorded commands, each FMI call, and the loop with a no-op controller and plant.  Targets:
pythonfmu surrogate FMU >= 20x real time, native surrogate FMU >= 50x.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from ebs_surrogate.closedloop.controllers import nominal_controller
from ebs_surrogate.closedloop.harness import (
    INPUT,
    OUTPUTS,
    FmuPlant,
    NarxPlant,
    PhysicsPlant,
    Plant,
    run_closed_loop,
)
from ebs_surrogate.closedloop.scenarios import load_scenario

TS = 1e-3


class FmpyListPlant:
    """The baseline: an FMU plant stepped through fmpy's own list API, flag read every step."""

    def __init__(self, path: Path) -> None:
        md = read_model_description(str(path))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        self._in, self._out = [vr[INPUT]], [vr[n] for n in OUTPUTS]
        self._flag = [vr["extrapolating"]]
        self._fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                              modelIdentifier=md.coSimulation.modelIdentifier,
                              instanceName="baseline")
        self._fmu.instantiate()
        self._started, self._k, self.extrapolated = False, 0, False

    def reset(self) -> tuple[float, float]:
        fmu = self._fmu
        if self._started:
            fmu.reset()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        self._started, self._k = True, 0
        p, v = fmu.getReal(self._out)
        return p, v

    def step(self, u: float) -> tuple[float, float]:
        fmu = self._fmu
        fmu.setReal(self._in, [u])
        fmu.doStep(self._k * TS, TS)  # fmpy raises on Discard and Error
        self._k += 1
        p, v = fmu.getReal(self._out)
        if fmu.getBoolean(self._flag)[0]:
            self.extrapolated = True
        return p, v

    def close(self) -> None:
        self._fmu.terminate()
        self._fmu.freeInstance()


class _NoController:
    sample_time = TS

    def reset(self) -> None:
        pass

    def update(self, reference_bar: float, measured_bar: float) -> float:
        return 0.0


class _NoPlant:
    def reset(self) -> tuple[float, float]:
        return 0.0, 0.0

    def step(self, plunger_cmd_mm: float) -> tuple[float, float]:
        return 0.0, 0.0


def _rounds(plants: dict[str, Plant], repeat: int, scenario: str
            ) -> dict[str, list[tuple[float, float, int, str]]]:
    """``repeat`` rounds, each path once per round: (wall s, CPU s, samples, message) per run."""
    sc = load_scenario(scenario)
    runs: dict[str, list[tuple[float, float, int, str]]] = {name: [] for name in plants}
    for _ in range(repeat):
        for name, plant in plants.items():
            controller = nominal_controller()  # python-control design: set-up, timed apart
            t0, c0 = time.perf_counter(), time.process_time()
            res = run_closed_loop(controller, plant, sc, seed=0)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            runs[name].append((wall, cpu, res.n_samples, res.message))
    return runs


def _best_ns(fn: Callable[[], Any], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        fn()
        best = min(best, time.perf_counter_ns() - t0)
    return best


def _breakdown(path: Path, scenario: str, repeat: int) -> list[tuple[str, float]]:
    """Microseconds per sample of each part of a native-surrogate run, timed alone."""
    sc = load_scenario(scenario)
    controller = nominal_controller()
    with FmuPlant(path) as plant:
        res = run_closed_loop(controller, plant, sc, seed=0)
        refs, meas, cmds = res.reference.tolist(), res.measured.tolist(), res.command.tolist()
        n = len(cmds)
        calls = plant._calls  # the plant's own prebuilt ctypes calls
        set_real, do_step, get_real, get_flag = calls.bound()

        def ctl() -> None:
            controller.reset()
            update = getattr(controller, "update_function", controller.update)
            for r, m in zip(refs, meas, strict=True):
                update(r, m)

        def step() -> None:
            plant.reset()
            fn = getattr(plant, "step_function", plant.step)
            for u in cmds:
                fn(u)

        def call(fn: Callable[[], int]) -> Callable[[], None]:
            def loop() -> None:
                for _ in cmds:
                    fn()
            return loop

        def doStep() -> None:
            plant.reset()
            t = calls.t
            calls.h.value = TS
            for k in range(n):
                t.value = k * TS
                do_step()

        parts = [
            ("controller (update)", ctl),
            ("plant step (FmuPlant)", step),
            ("  fmi2SetReal", call(set_real)),
            ("  fmi2DoStep", doStep),
            ("  fmi2GetReal", call(get_real)),
            ("  fmi2GetBoolean", call(get_flag)),
            ("loop, no-op controller and plant",
             lambda: run_closed_loop(_NoController(), _NoPlant(), sc)),
            ("whole run", lambda: run_closed_loop(controller, plant, sc, seed=0)),
        ]
        return [(name, _best_ns(fn, repeat) / n / 1e3) for name, fn in parts]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, help="trained surrogate model file (JSON)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--scenario", default="hold_50bar", help="scenario name (default hold_50bar)")
    args = ap.parse_args()
    from ebs_surrogate.fmu.export import export_model_fmu, export_physics_fmu

    duration = load_scenario(args.scenario).duration
    load0 = os.getloadavg()
    breakdown: list[tuple[str, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        phys = export_physics_fmu(Path(tmp) / "ActuatorPhysics.fmu")
        plants: dict[str, Any] = {"physics in-process": PhysicsPlant(),
                                  "physics FMU": FmuPlant(phys)}
        if args.model is not None:
            from ebs_surrogate.identification.modelfile import load_model

            surr = export_model_fmu(args.model, Path(tmp) / "Surrogate.fmu")
            native = export_model_fmu(args.model, Path(tmp) / "SurrogateNative.fmu",
                                      runtime="native")
            plants["surrogate in-process"] = NarxPlant(load_model(args.model))
            plants["surrogate FMU"] = FmuPlant(surr)
            plants["surrogate native FMU"] = FmuPlant(native)
            plants["native, fmpy list API"] = FmpyListPlant(native)
        try:
            runs = _rounds(plants, args.repeat, args.scenario)
        finally:
            for plant in plants.values():
                close = getattr(plant, "close", None)
                if close is not None:
                    close()
        if args.model is not None:
            breakdown = _breakdown(native, args.scenario, args.repeat)
    design = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        nominal_controller()
        design.append(time.perf_counter() - t0)
    load1 = os.getloadavg()
    print(f"closed loop, {args.scenario}: {duration:g} s at 1 kHz, {args.repeat} rounds; "
          f"controller design (set-up, not in the runs): {1e3 * min(design):.0f} ms; "
          f"load average {load0[0]:.2f} before, {load1[0]:.2f} after ({os.cpu_count()} CPUs)")
    print(f"  {'path':24s} {'us/sample: best':>15s} {'median':>7s} {'worst':>7s}"
          f"  {'x real time: best':>17s} {'median':>7s}  cpu/wall")
    us: dict[str, float] = {}
    for name, rs in runs.items():
        n, message = rs[0][2], rs[0][3]
        per = sorted(1e6 * wall / n for wall, _, _, _ in rs)
        med = statistics.median(per)
        us[name] = med
        mid = sorted(rs)[len(rs) // 2]
        print(f"  {name:24s} {per[0]:15.1f} {med:7.1f} {per[-1]:7.1f}  {1e3 / per[0]:17.1f}"
              f" {1e3 / med:7.1f}  {mid[1] / mid[0]:8.2f}  ({n} samples, {message})")
    print(f"  FMU cost, physics:   {us['physics FMU'] / us['physics in-process']:.1f}x per "
          "sample (medians)")
    if "surrogate FMU" in us:
        nat = us["surrogate native FMU"]
        print(f"  FMU cost, surrogate: {us['surrogate FMU'] / us['surrogate in-process']:.1f}x"
              " per sample (medians)")
        print(f"  native FMU, harness vs fmpy list API (baseline, same run): "
              f"{us['native, fmpy list API'] / nat:.2f}x cheaper per sample")
        print(f"  native vs pythonfmu surrogate FMU: {us['surrogate FMU'] / nat:.1f}x cheaper "
              "per sample")
        ok = 1e3 / us["surrogate FMU"] >= 20.0
        print(f"  surrogate FMU >= 20x real time (median): {'yes' if ok else 'NO'}")
        ok = 1e3 / nat >= 50.0
        print(f"  surrogate native FMU >= 50x real time (median): {'yes' if ok else 'NO'}")
        print("  a native-surrogate sample, each part timed alone (best of the rounds):")
        for name, value in breakdown:
            print(f"    {name:34s} {value:6.2f} us/sample")


if __name__ == "__main__":
    main()
