"""Benchmark: wall time of ``generate_default()`` and the fast integrator vs ``solve_ivp``.

Run with ``python benchmarks/bench_generate.py``. Prints, side by side, the real-time factor
(simulated s / wall s) of the fixed-step actuator integrator and of the same equations
integrated by ``scipy.integrate.solve_ivp`` (LSODA, rtol 1e-8, restarted every 1 ms sample),
their ratio and the largest pressure difference. Nothing is asserted.
"""

from __future__ import annotations

import time

import numpy as np

from ebs_surrogate.plant import PlantParams, generate_default, simulate_actuator
from ebs_surrogate.plant.reference import simulate_actuator_reference

BASELINE_S = 3.0
TS = 1e-3


def main() -> None:
    t0 = time.perf_counter()
    sets = generate_default(0)
    wall = time.perf_counter() - t0
    sim = sum(d.duration for d in sets.values())
    print(f"generate_default(): {sim:.0f} s simulated in {wall:.2f} s wall "
          f"-> real-time factor {sim / wall:.1f}")
    for key, d in sets.items():
        print(f"  {key:5s} {d.duration:5.1f} s  demand 0..{d['pressure_demand'].max():5.1f} bar  "
              f"pressure {d['actuator_pressure'].min():5.2f}..{d['actuator_pressure'].max():6.1f}"
              " bar")

    # same command for both integrators: the first seconds of the training command, kept
    # away from the end stops (the reference leaves them out)
    cmd = np.clip(sets["train"]["plunger_cmd"], 0.5, None)
    start = int(np.argmax(cmd > 3.0))
    cmd = np.concatenate([np.full(20, 0.5), cmd[start:start + int(BASELINE_S / TS)]])
    params = PlantParams(w_eta_rad_s=2.0)
    n = cmd.shape[0]
    t0 = time.perf_counter()
    fast = simulate_actuator(cmd, params=params, noise=False)
    w_fast = time.perf_counter() - t0
    t0 = time.perf_counter()
    ref = simulate_actuator_reference(cmd, params=params, method="LSODA", rtol=1e-8)
    w_ref = time.perf_counter() - t0
    dp = fast["actuator_pressure"] - ref[:, 4] * 1e-5
    rt_fast, rt_ref = n * TS / w_fast, n * TS / w_ref
    print()
    print(f"actuator, {n * TS:.2f} s of the training command "
          "(smooth screw switch, w_eta = 2 rad/s)")
    print(f"  {'integrator':32s} {'wall [s]':>9s} {'RT factor':>10s}")
    print(f"  {'fixed step 4 x 0.25 ms (ours)':32s} {w_fast:9.3f} {rt_fast:10.1f}")
    print(f"  {'solve_ivp LSODA rtol 1e-8':32s} {w_ref:9.3f} {rt_ref:10.2f}")
    print(f"  speed-up (ratio of RT factors): {rt_fast / rt_ref:.0f}x")
    print(f"  pressure difference: max {np.abs(dp).max():.3f} bar, "
          f"rms {np.sqrt(np.mean(dp**2)):.3f} bar "
          f"(range 0..{ref[:, 4].max() * 1e-5:.0f} bar)")


if __name__ == "__main__":
    main()
