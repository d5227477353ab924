"""Wall time of a 10 s closed-loop scenario (hold_50bar, 1 kHz) through each plant path.

Usage::

    python benchmarks/bench_closed_loop.py [--model MODEL.json] [--repeat 3]

Paths timed: the physics plant in-process and as an FMU, and -- given a trained surrogate model
file -- the surrogate evaluated in-process (``narx.FreeRun``), as a pythonfmu FMU and as a
native (C) FMU.  Prints the real-time factor of each (targets: pythonfmu surrogate FMU >= 20x,
native surrogate FMU >= 50x) and the FMU/in-process ratios.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from ebs_surrogate.closedloop.controllers import nominal_controller
from ebs_surrogate.closedloop.harness import (
    FmuPlant,
    NarxPlant,
    PhysicsPlant,
    Plant,
    run_closed_loop,
)
from ebs_surrogate.closedloop.scenarios import load_scenario


def _time(make_plant: Callable[[], Plant], repeat: int) -> tuple[float, int, str]:
    """Best wall time (s), samples completed and the run's message."""
    sc = load_scenario("hold_50bar")
    best = float("inf")
    for _ in range(repeat):
        plant = make_plant()
        t0 = time.perf_counter()
        res = run_closed_loop(nominal_controller(), plant, sc, seed=0)
        best = min(best, time.perf_counter() - t0)
        close = getattr(plant, "close", None)
        if close is not None:
            close()
    return best, res.n_samples, res.message


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, help="trained surrogate model file (JSON)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    from ebs_surrogate.fmu.export import export_model_fmu, export_physics_fmu

    duration = load_scenario("hold_50bar").duration
    rows: dict[str, tuple[float, int, str]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        phys = export_physics_fmu(Path(tmp) / "ActuatorPhysics.fmu")
        rows["physics in-process"] = _time(PhysicsPlant, args.repeat)
        rows["physics FMU"] = _time(lambda: FmuPlant(phys), args.repeat)
        if args.model is not None:
            from ebs_surrogate.modelfile import load_model

            model = load_model(args.model)
            surr = export_model_fmu(args.model, Path(tmp) / "Surrogate.fmu")
            rows["surrogate in-process"] = _time(lambda: NarxPlant(model), args.repeat)
            rows["surrogate FMU"] = _time(lambda: FmuPlant(surr), args.repeat)
            native = export_model_fmu(args.model, Path(tmp) / "SurrogateNative.fmu",
                                      runtime="native")
            rows["surrogate native FMU"] = _time(lambda: FmuPlant(native), args.repeat)
    print(f"closed loop, {duration:g} s scenario at 1 kHz (best of {args.repeat})")
    us = {}
    for name, (wall, n, message) in rows.items():
        us[name] = 1e6 * wall / n
        simulated = n * 1e-3
        print(f"  {name:22s} {wall:7.3f} s wall  {us[name]:6.1f} us/sample"
              f"  {simulated / wall:7.1f}x real time  ({n} samples, {message})")
    print(f"  FMU cost, physics:   {us['physics FMU'] / us['physics in-process']:.1f}x per sample")
    if "surrogate FMU" in rows:
        ratio = us["surrogate FMU"] / us["surrogate in-process"]
        print(f"  FMU cost, surrogate: {ratio:.1f}x per sample")
        ok = 1e3 / us["surrogate FMU"] >= 20.0
        print(f"  surrogate FMU >= 20x real time: {'yes' if ok else 'NO'}")
        gain = us["surrogate FMU"] / us["surrogate native FMU"]
        print(f"  native vs pythonfmu surrogate FMU: {gain:.1f}x cheaper per sample")
        ok = 1e3 / us["surrogate native FMU"] >= 50.0
        print(f"  surrogate native FMU >= 50x real time: {'yes' if ok else 'NO'}")


if __name__ == "__main__":
    main()
