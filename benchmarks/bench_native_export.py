"""Export time of a native FMU (linux64 + win64 + darwin64) with a warm zig cache.

The first export warms zig's global cache (the MinGW C runtime for win64 is the slow part); the
timed exports that follow are what a user sees afterwards (target: <= 10 s per FMU).  The
baseline, measured in the same run, is the pythonfmu export of the same model.

Usage::

    python benchmarks/bench_native_export.py [--model MODEL.json] [--repeat 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from ebs_surrogate.fmu.export import export_model_fmu
from ebs_surrogate.identification.modelfile import save_model


def _model_file(tmp: Path) -> Path:
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from tests.test_fmu import actuator_model  # the seeded random actuator-shaped model

    return save_model(actuator_model(), tmp / "actuator.json")


def main(argv: list[str] | None = None) -> None:
    """Warm the cache, then time native and pythonfmu exports; print seconds and the ratio."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, help="model file (default: a seeded random model)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        model = args.model or _model_file(tmp)
        t0 = time.perf_counter()
        export_model_fmu(model, tmp / "warm.fmu", runtime="native", progress=print)
        warm = time.perf_counter() - t0
        times = {"native": [], "pythonfmu": []}
        for i in range(args.repeat):
            for runtime in times:
                t0 = time.perf_counter()
                export_model_fmu(model, tmp / f"{runtime}{i}.fmu", runtime=runtime)
                times[runtime].append(time.perf_counter() - t0)
    best = {k: min(v) for k, v in times.items()}
    print(f"first native export (warms the zig cache if cold): {warm:.1f} s")
    for runtime, values in times.items():
        print(f"{runtime:10s} export: best {best[runtime]:.2f} s, all "
              + ", ".join(f"{v:.2f}" for v in values))
    print(f"native / pythonfmu export time: {best['native'] / best['pythonfmu']:.2f}")
    print(f"native export <= 10 s with a warm cache: {'yes' if best['native'] <= 10 else 'NO'}")


if __name__ == "__main__":
    main()
