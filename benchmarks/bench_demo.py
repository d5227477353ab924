"""The demo's wall time: the paper study in a second process against all in one process.

Usage::

    python benchmarks/bench_demo.py [--seed 0]

Runs the whole demo twice into temporary folders, in this order:

* baseline: every step in one process (``run_demo(worker=False)``, the API's default);
* ``ebs-surrogate demo``'s way: the paper study in a second process while this one trains the
  actuator model (``run_demo(worker=True)``).

Printed: each run's step times and total, the ratio of the totals, and whether the two runs
wrote byte-identical model files and the same report apart from its timing table.  The issue's
target is a demo of at most 3 minutes on two cores.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from ebs_surrogate.reporting.demo import run_demo


def _run(root: Path, seed: int, worker: bool) -> tuple[float, dict[str, float], Path]:
    out = root / ("worker" if worker else "one-process")
    t0 = time.perf_counter()
    run = run_demo(out, seed=seed, progress=False, worker=worker)
    return time.perf_counter() - t0, run.summary["timing_s"], out


def _report_without_timing(path: Path) -> list[str]:
    text = path.read_text().splitlines()
    cut = next((i for i, line in enumerate(text) if line.startswith("## 6. Timing")), len(text))
    return text[:cut]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        runs = {worker: _run(root, args.seed, worker) for worker in (False, True)}
        for worker, (total, steps, _) in runs.items():
            print("paper study in a second process" if worker else "one process (baseline)")
            for name, seconds in steps.items():
                print(f"  {name:<48}{seconds:8.1f} s")
            print(f"  {'whole demo':<48}{total:8.1f} s")
        base, mine = runs[False][0], runs[True][0]
        print(f"ratio (second process / one process): {mine / base:.2f}")
        a, b = runs[False][2], runs[True][2]
        models = sorted(p.name for p in (a / "models").glob("*.json"))
        same = all((a / "models" / n).read_bytes() == (b / "models" / n).read_bytes()
                   for n in models)
        print(f"model files byte-identical: {same} ({', '.join(models)})")
        alike = (_report_without_timing(a / "report.md")
                 == _report_without_timing(b / "report.md"))
        print(f"report identical before its timing table: {alike}")


if __name__ == "__main__":
    main()
