"""Wall time of a closed-loop scenario (default hold_50bar: 10 s at 1 kHz) through each plant path.

Usage::

    python benchmarks/bench_closed_loop.py [--model MODEL.json] [--repeat 3] [--scenario NAME]

One run is :func:`ebs_surrogate.harness.run_closed_loop` with the nominal controller, from the
plant's reset to the last sample.  Set-up is not timed: building and instantiating the plant,
and designing the controller (python-control: ``design_pi`` with its margins and two ``c2d``),
whose time is printed on its own line.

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


def _time(make_plant: Callable[[], Plant], repeat: int, scenario: str
          ) -> tuple[float, int, str]:
    """Best wall time (s), samples completed and the run's message."""
    sc = load_scenario(scenario)
    best = float("inf")
    for _ in range(repeat):
        plant = make_plant()
        controller = nominal_controller()  # python-control design: set-up, timed apart
        t0 = time.perf_counter()
        res = run_closed_loop(controller, plant, sc, seed=0)
        best = min(best, time.perf_counter() - t0)
        close = getattr(plant, "close", None)
        if close is not None:
            close()
    return best, res.n_samples, res.message


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, help="trained surrogate model file (JSON)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--scenario", default="hold_50bar", help="scenario name (default hold_50bar)")
    args = ap.parse_args()
    from ebs_surrogate.fmu.export import export_model_fmu, export_physics_fmu

    duration = load_scenario(args.scenario).duration
    rows: dict[str, tuple[float, int, str]] = {}
    run = (args.repeat, args.scenario)
    with tempfile.TemporaryDirectory() as tmp:
        phys = export_physics_fmu(Path(tmp) / "ActuatorPhysics.fmu")
        rows["physics in-process"] = _time(PhysicsPlant, *run)
        rows["physics FMU"] = _time(lambda: FmuPlant(phys), *run)
        if args.model is not None:
            from ebs_surrogate.identification.modelfile import load_model

            model = load_model(args.model)
            surr = export_model_fmu(args.model, Path(tmp) / "Surrogate.fmu")
            rows["surrogate in-process"] = _time(lambda: NarxPlant(model), *run)
            rows["surrogate FMU"] = _time(lambda: FmuPlant(surr), *run)
            native = export_model_fmu(args.model, Path(tmp) / "SurrogateNative.fmu",
                                      runtime="native")
            rows["surrogate native FMU"] = _time(lambda: FmuPlant(native), *run)
    design = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        nominal_controller()
        design.append(time.perf_counter() - t0)
    print(f"closed loop, {args.scenario}: {duration:g} s at 1 kHz (best of {args.repeat}); "
          f"controller design (set-up, not in the runs): {1e3 * min(design):.0f} ms")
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
