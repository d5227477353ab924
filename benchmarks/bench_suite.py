"""Wall time of the 8-scenario ``ebs-surrogate test`` suite through the surrogate FMU.

Usage::

    python benchmarks/bench_suite.py --model actuator.json [--repeat 3] [--equivalence]

Timed, best of ``--repeat``:

* **baseline** -- the same scenarios in-process (``NarxPlant`` + the nominal controller, no FMU,
  no files): the cost of the simulation alone;
* ``run_suite`` through the surrogate FMU with the nominal controller, writing every result
  folder, ``summary.json`` and the JUnit report, as ``ebs-surrogate test`` does by default
  (target: <= 10 s);
* the same with the example controller FMU instead of the in-process controller, and with the
  plots (``--plots``).

Prints each wall time, its ratio to the baseline and the simulated time.  ``--equivalence`` also
prints the largest difference (relative to each signal's range) between the controller FMU and
the in-process controller on the surrogate FMU and on the physics plant, and between the physics
plant behind SI-unit variables (``--plant-map``) and the original.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ebs_surrogate.closedloop.controllers import nominal_controller
from ebs_surrogate.closedloop.harness import ClosedLoopResult, NarxPlant, run_closed_loop
from ebs_surrogate.closedloop.scenarios import known_scenarios, load_scenario
from ebs_surrogate.closedloop.suite import run_suite
from ebs_surrogate.identification.modelfile import load_model

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests.slaves import EXAMPLES, SI_PLANT, build_fmu, set_units  # noqa: E402

SI_MAP = "plunger_cmd=x_cmd,actuator_pressure=p_sys,actuator_volume=v_disp"


def _best(fn, repeat: int) -> tuple[float, float]:
    """Best wall time and best CPU time of this process (s)."""
    best, cpu = float("inf"), float("inf")
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        best = min(best, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return best, cpu


def _in_process(model) -> None:
    for name in known_scenarios():
        run_closed_loop(nominal_controller(), NarxPlant(model), load_scenario(name))


def _rel(a: ClosedLoopResult, b: ClosedLoopResult) -> float:
    worst = 0.0
    for x, y in ((a.pressure, b.pressure), (a.command, b.command),
                 (a.outputs["actuator_volume"], b.outputs["actuator_volume"])):
        span = float(x.max() - x.min()) or 1.0
        worst = max(worst, float(np.max(np.abs(x - y))) / span)
    return worst


def _suite_diff(plant: str, ctrl_a: str, ctrl_b: str, tmp: Path, plant_map: str | None = None,
                plant_b: str | None = None) -> float:
    a = run_suite(plant, ctrl_a, tmp / "a", plant_map=plant_map, plot=False).runs
    b = run_suite(plant_b or plant, ctrl_b, tmp / "b", plot=False).runs
    return max(_rel(x.result, y.result) for x, y in zip(a, b, strict=True))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, required=True, help="trained actuator model (JSON)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--equivalence", action="store_true")
    args = ap.parse_args()
    from ebs_surrogate.fmu.export import export_model_fmu

    model = load_model(args.model)
    simulated = sum(load_scenario(s).duration for s in known_scenarios())
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        surr = str(export_model_fmu(args.model, tmp / "Surrogate.fmu"))
        ctrl_fmu = str(build_fmu(EXAMPLES / "nominal_controller_fmu.py", tmp))
        rows = {
            "baseline: in-process, no files": _best(lambda: _in_process(model), args.repeat),
            "suite, surrogate FMU (CLI default)": _best(
                lambda: run_suite(surr, "nominal", tmp / "s1", junit=tmp / "r.xml"), args.repeat),
            "suite, surrogate + controller FMU": _best(
                lambda: run_suite(surr, ctrl_fmu, tmp / "s2", junit=tmp / "r.xml"), args.repeat),
            "suite, surrogate FMU, with plots": _best(
                lambda: run_suite(surr, "nominal", tmp / "s3", plot=True), args.repeat),
        }
        base = rows["baseline: in-process, no files"][0]
        print(f"8-scenario suite, {simulated:g} s simulated at 1 kHz (best of {args.repeat})")
        for name, (wall, cpu) in rows.items():
            print(f"  {name:36s} {wall:7.2f} s wall ({cpu:6.2f} s CPU)  {wall / base:5.2f}x "
                  f"baseline  {simulated / wall:6.1f}x real time")
        ok = rows["suite, surrogate FMU (CLI default)"][0] <= 10.0
        print(f"  suite (CLI default: results, summary, JUnit) <= 10 s wall: "
              f"{'yes' if ok else 'NO'}")
        if args.equivalence:
            si = set_units(build_fmu(SI_PLANT, tmp, cls="SiPlant"),
                           {"x_cmd": "m", "p_sys": "Pa", "v_disp": "m3"})
            print("largest difference, relative to each signal's range, over all 8 scenarios:")
            print(f"  controller FMU vs in-process, surrogate FMU: "
                  f"{_suite_diff(surr, ctrl_fmu, 'nominal', tmp):.3g}")
            print(f"  controller FMU vs in-process, physics plant: "
                  f"{_suite_diff('physics', ctrl_fmu, 'nominal', tmp):.3g}")
            print(f"  SI-unit plant via --plant-map vs physics:    "
                  f"{_suite_diff(str(si), 'nominal', 'nominal', tmp, SI_MAP, 'physics'):.3g}")


if __name__ == "__main__":
    main()
