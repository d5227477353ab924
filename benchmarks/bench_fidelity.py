"""Cost of the fidelity envelope: one FMU instance reset between runs vs one instance per run.

Usage::

    python benchmarks/bench_fidelity.py [--model MODEL.json] [--grid coarse|full] [--repeat 2]

Runs the envelope grid's closed-loop cases on a plant FMU (the surrogate exported from
``--model``, or the physics plant FMU when no model is given) two ways and prints the wall time
of each, the real-time factor and the ratio:

* baseline: a new ``FmuPlant`` (extract, instantiate) for every run, as
  ``ebs-surrogate closed-loop`` does once per invocation;
* ``ebs-surrogate fidelity``'s way: one instance, ``fmi2Reset`` between runs.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from ebs_surrogate.closedloop.controllers import make_controller
from ebs_surrogate.closedloop.fidelity import GRIDS
from ebs_surrogate.closedloop.harness import FmuPlant, run_closed_loop


def _per_run(fmu: Path, cases: list) -> float:
    t0 = time.perf_counter()
    for _, sc in cases:
        with FmuPlant(fmu, sample_time=sc.sample_time) as plant:
            run_closed_loop(make_controller("nominal", sample_time=sc.sample_time), plant, sc)
    return time.perf_counter() - t0


def _reused(fmu: Path, cases: list) -> float:
    t0 = time.perf_counter()
    with FmuPlant(fmu, sample_time=cases[0][1].sample_time) as plant:
        for _, sc in cases:
            run_closed_loop(make_controller("nominal", sample_time=sc.sample_time), plant, sc)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, help="surrogate model file (default: physics FMU)")
    ap.add_argument("--grid", choices=["coarse", "full"], default="coarse")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    from ebs_surrogate.fmu.export import export_model_fmu, export_physics_fmu

    cases = GRIDS[args.grid].scenarios()
    simulated = sum(sc.duration for _, sc in cases)
    with tempfile.TemporaryDirectory() as tmp:
        if args.model is not None:
            fmu = Path(export_model_fmu(args.model, Path(tmp) / "Surrogate.fmu"))
        else:
            fmu = Path(export_physics_fmu(Path(tmp) / "Physics.fmu"))
        base = min(_per_run(fmu, cases) for _ in range(args.repeat))
        mine = min(_reused(fmu, cases) for _ in range(args.repeat))
    print(f"{args.grid} grid: {len(cases)} runs, {simulated:.1f} s simulated at 1 kHz, "
          f"{fmu.name} (best of {args.repeat})")
    print(f"  baseline, instance per run: {base:7.2f} s wall  {simulated / base:6.1f}x real time")
    print(f"  one instance, reset:        {mine:7.2f} s wall  {simulated / mine:6.1f}x real time")
    print(f"  ratio baseline / reset:     {base / mine:.2f}x")


if __name__ == "__main__":
    main()
