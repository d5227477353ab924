"""The full FMI conformance suite on the project's FMUs, with a trivial pythonfmu FMU as baseline.

Builds (or takes) the FMUs, runs :func:`ebs_surrogate.fmu.conformance.run_suite` with
``--episodes`` episodes per FMU (default 300, the issue's target) and ``--cycles``
instantiate/free cycles (default 500), prints the report of every FMU, the time per episode,
and the memory per cycle next to a trivial pythonfmu FMU (copy ``u -> y``) measured in the same
run.  Exit code 1 if any FMU has a violation.

Usage::

    python benchmarks/bench_conformance.py [--episodes 300] [--cycles 500] [--seed 0]
    python benchmarks/bench_conformance.py --fmu actuator.fmu --fmu physics.fmu
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from pythonfmu import FmuBuilder

from ebs_surrogate.fmu import conformance as fc
from ebs_surrogate.fmu.conformance_host import load_info
from ebs_surrogate.fmu.conformance_worker import memory_per_cycle
from ebs_surrogate.fmu.export import export_model_fmu, export_physics_fmu
from ebs_surrogate.identification.modelfile import save_model

sys.path.insert(0, str(Path(__file__).parent))
import bench_fmu  # noqa: E402  (the same seeded bench models)


def _build(tmp: Path) -> list[str]:
    paper = bench_fmu._model("bench_paper", (4, 4), ("pedal_travel", "mc_pressure"),
                             ("actuator_volume", "actuator_pressure"),
                             [("pedal_travel", 1), ("mc_pressure", 1)], seed=0)
    act = bench_fmu._model("bench_actuator", (1, 3, 1, 1, 1), ("plunger_cmd",),
                           ("actuator_pressure", "actuator_volume"),
                           bench_fmu._actuator_terms(5), seed=1)
    out = [str(export_model_fmu(save_model(m, tmp / f"{m.name}.json"), tmp / f"{m.name}.fmu"))
           for m in (paper, act)]
    out.append(str(export_physics_fmu(tmp / "physics.fmu")))
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the suite; print reports and the memory baseline."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fmu", action="append", help="FMU to check (default: build the three)")
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--cycles", type=int, default=500)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--per-process", type=int, default=10)
    ap.add_argument("--json", help="write the reports as JSON")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        fmus = args.fmu or _build(tmp)
        script = tmp / "bench_trivial_copy.py"
        script.write_text(bench_fmu.TRIVIAL)
        trivial = str(FmuBuilder.build_FMU(script, dest=tmp / "baseline.fmu"))
        t0 = time.perf_counter()
        reports = fc.run_suite(fmus, episodes=args.episodes, seed=args.seed, steps=args.steps,
                               cycles=args.cycles, per_process=args.per_process,
                               progress=None)
        elapsed = time.perf_counter() - t0
        base_heap, base_rss = memory_per_cycle(load_info(trivial), args.cycles)
    for rep in reports:
        print(fc.format_report(rep))
    n_ep = sum(r.episodes for r in reports)
    print(f"\n{n_ep} episodes in {elapsed:.0f} s ({elapsed / max(n_ep, 1):.2f} s per episode, "
          f"memory cycles included)")
    print(f"memory per cycle of a trivial pythonfmu FMU (baseline, same run): Python heap "
          f"{base_heap:.2f} kB, RSS {base_rss:.2f} kB")
    for rep in reports:
        if rep.memory_kb_per_cycle is not None:
            print(f"  {Path(rep.path).name:24s} heap {rep.memory_kb_per_cycle:6.2f} kB "
                  f"({rep.memory_kb_per_cycle / base_heap:.2f} x baseline), "
                  f"RSS {rep.rss_kb_per_cycle:6.2f} kB")
    if args.json:
        Path(args.json).write_text(json.dumps([r.to_dict() for r in reports], indent=1) + "\n")
    return 1 if any(r.n_violations for r in reports) else 0


if __name__ == "__main__":
    sys.exit(main())
