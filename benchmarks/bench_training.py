"""Benchmark: CANFIS training time against one ``numpy.linalg.lstsq`` of the same design matrix.

Run with ``python benchmarks/bench_training.py`` (add ``--quick`` to skip N = 600 000). Compare
``OPENBLAS_NUM_THREADS=1 python benchmarks/bench_training.py`` with the default thread count.

Problems (all with ``fit_canfis`` defaults: ``max_iter=100``, ``tol=1e-7``, ``gtol=1e-9``):

* ``paper``: the real ``--preset paper`` matrices (pedal travel, master-cylinder pressure ->
  actuator volume and pressure; d = 2, n = 4 x 4 = 16 rules, m = 2) from
  ``ebs_surrogate.plant.generate_default()``;
* ``actuator (n)``: the actuator NARX regressors (d = 3, m = 2) of the same data with
  ``n = (1, 4, 1)`` and ``(3, 4, 1)``;
* ``pv-map``: a synthetic, smooth pressure-volume-like 2-input map plus 0.3 % noise, N = 60k
  and 600k (d = 2, n = 4, m = 2).

Printed per problem: fit time, iterations, stop reason, one ``lstsq`` of the design matrix at
the initial premises, their ratio, and peak memory traced by ``tracemalloc`` during a separate
fit (tracing slows numpy's allocations, so the timed fit runs untraced).
"""

from __future__ import annotations

import sys
import time
import tracemalloc
import warnings
from collections.abc import Callable

import numpy as np

from ebs_surrogate.errors import ConvergenceWarning
from ebs_surrogate.identification import jacobians
from ebs_surrogate.identification.training import fit_canfis, initial_premises

Problem = tuple[str, np.ndarray, np.ndarray, tuple[int, ...]]


def pv_map(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Pedal travel and volume -> a stiffening pressure curve and a volume, plus 0.3 % noise."""
    rng = np.random.default_rng(seed)
    travel = rng.uniform(0.0, 40.0, n)  # mm
    vol = 0.38 * travel + rng.uniform(-0.5, 0.5, n)  # cm3
    pressure = 0.6 * vol + 0.04 * vol**2 + 2.0 * np.expm1(0.25 * np.clip(vol - 8.0, 0, None))
    volume = 0.95 * vol + 0.2 * np.tanh(0.2 * (travel - 20.0))
    X = np.column_stack([travel, vol])
    Y = np.column_stack([pressure, volume])
    Y += 0.003 * np.abs(Y).mean(axis=0) * rng.standard_normal(Y.shape)
    return X, Y


def real_problems() -> list[Problem]:
    """The paper preset and the actuator NARX shapes on the embedded reference plant's data."""
    from ebs_surrogate.identification.regressors import PRESETS, stack_matrices
    from ebs_surrogate.plant import generate_default

    sets = generate_default()
    train = [sets["train"]]
    X, Y = stack_matrices(train, PRESETS["paper"].structure())
    out: list[Problem] = [("paper", X, Y, (4, 4))]
    try:
        from ebs_surrogate.identification.regressors import servo_error_structure

        act = servo_error_structure(train)
    except ImportError:  # older regressor module
        act = PRESETS["actuator"].structure()
    Xa, Ya = stack_matrices(train, act)
    if Xa.shape[1] == 3:
        out += [(f"actuator {n}", Xa, Ya, n) for n in ((1, 4, 1), (3, 4, 1))]
    return out


def _timed(f: Callable[[], object], repeat: int = 1) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return float(best)


def run(name: str, X: np.ndarray, Y: np.ndarray, n_mfs: tuple[int, ...]) -> None:
    mm = jacobians.design_matrix(initial_premises(n_mfs, X.min(axis=0), X.max(axis=0)), X)
    t_ls = _timed(lambda: np.linalg.lstsq(mm, Y, rcond=None), repeat=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        t0 = time.perf_counter()
        res = fit_canfis(X, Y, n_mfs)
        t_fit = time.perf_counter() - t0
        tracemalloc.start()
        fit_canfis(X, Y, n_mfs, max_iter=3)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    k = jacobians.premise_vector(res.params).size
    shape = f"{mm.shape[0]}x{mm.shape[1]}"
    print(f"  {name:<22}{shape:>10}{k:>4}{t_fit:>9.2f}{res.n_iter:>6}  {res.status}"
          f"{t_ls * 1e3:>10.1f}{t_fit / t_ls:>8.0f}{t_fit / t_ls / max(res.n_iter, 1):>7.1f}"
          f"{peak / 2**20:>9.0f}{(X.nbytes + Y.nbytes) / 2**20:>8.0f}")


def main(argv: list[str]) -> None:
    quick = "--quick" in argv
    print("fit_canfis vs one numpy.linalg.lstsq of the same design matrix")
    print(f"  {'problem':<22}{'M':>10}{'P':>4}{'fit [s]':>9}{'iter':>6}  st"
          f"{'lstsq[ms]':>10}{'ratio':>8}{'/iter':>7}{'peak MiB':>9}{'X,Y MiB':>8}")
    problems = real_problems()
    for n in (60_000,) if quick else (60_000, 600_000):
        X, Y = pv_map(n)
        problems.append((f"pv-map N={n}", X, Y, (4, 4)))
    for name, X, Y, n_mfs in problems:
        run(name, X, Y, n_mfs)
    print("  st: 1 gtol, 2 tol, 3 mu blow-up, 0 max_iter")


if __name__ == "__main__":
    main(sys.argv[1:])
