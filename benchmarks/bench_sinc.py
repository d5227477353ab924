"""Benchmark: VarPro-LM CANFIS vs a classic ANFIS hybrid (LSE + gradient descent) baseline.

Run with ``python benchmarks/bench_sinc.py``. Prints, side by side, training time and test RMSE on
the two-input sinc problem (11 x 11 training grid, 41 x 41 test grid on [-10, 10]^2, 4 MFs per
input), then the training time of a synthetic N = 60 000, d = 2, n = 4, m = 2 problem against one
``numpy.linalg.lstsq`` of the same design matrix, and peak traced memory for N = 60k and 600k.
"""

from __future__ import annotations

import math
import time
import tracemalloc
import warnings

import numpy as np

from ebs_surrogate.errors import ConvergenceWarning
from ebs_surrogate.identification import jacobians
from ebs_surrogate.identification.training import fit_canfis, initial_premises
from ebs_surrogate.runtime import canfis


def sinc2(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """sin(x) sin(y) / (x y) with the removable singularity handled (np.sinc(0) = 1)."""
    return np.sinc(x / np.pi) * np.sinc(y / np.pi)


def grid(n: int) -> np.ndarray:
    g = np.linspace(-10.0, 10.0, n)
    a, b = np.meshgrid(g, g, indexing="ij")
    return np.column_stack([a.ravel(), b.ravel()])


def classic_anfis(
    X: np.ndarray, Y: np.ndarray, n_mfs: int, epochs: int = 300, step: float = 0.01
) -> canfis.CanfisParams:
    """Jang's hybrid rule: per epoch LSE for the consequents, then one normalised gradient step
    on the premises with consequents frozen; MATLAB ``anfis`` step-size rule (x1.1 after four
    consecutive error decreases, x0.9 after two consecutive decrease/increase alternations)."""
    d = X.shape[1]
    prem = initial_premises((n_mfs,) * d, X.min(axis=0), X.max(axis=0))
    v = jacobians.premise_vector(prem)
    errors: list[float] = []
    best: tuple[float, canfis.CanfisParams] | None = None
    for _ in range(epochs):
        pr = jacobians.premises_from_vector(prem.n_mfs, v)
        mm = jacobians.design_matrix(pr, X)
        theta = np.linalg.lstsq(mm, Y, rcond=None)[0]
        params = canfis.CanfisParams(pr.n_mfs, pr.centers, pr.log_widths,
                                     theta.reshape(pr.n_rules, d + 1, -1))
        e = Y - mm @ theta
        rmse = math.sqrt(float(np.mean(e * e)))
        if best is None or rmse < best[0]:
            best = (rmse, params)
        errors.append(rmse)
        if len(errors) >= 5 and all(errors[-k - 1] < errors[-k - 2] for k in range(4)):
            step *= 1.1
        if len(errors) >= 5:
            s = np.sign(np.diff(errors[-5:]))
            if np.array_equal(s, [-1, 1, -1, 1]) or np.array_equal(s, [1, -1, 1, -1]):
                step *= 0.9
        grad = -np.einsum("nj,njp->p", e, jacobians.output_jacobian(params, X))
        gn = float(np.linalg.norm(grad))
        if gn == 0:
            break
        v = v - step * grad / gn
    assert best is not None
    return best[1]


def rmse(params: canfis.CanfisParams, X: np.ndarray, Y: np.ndarray) -> float:
    return math.sqrt(float(np.mean((canfis.forward(params, X) - Y) ** 2)))


def bench_sinc() -> None:
    X, Xt = grid(11), grid(41)
    Y, Yt = sinc2(X[:, 0], X[:, 1])[:, None], sinc2(Xt[:, 0], Xt[:, 1])[:, None]
    t0 = time.perf_counter()
    res = fit_canfis(X, Y, 4, max_iter=200)
    t_ours = time.perf_counter() - t0
    t0 = time.perf_counter()
    base = classic_anfis(X, Y, 4, epochs=300)
    t_base = time.perf_counter() - t0
    r_ours, r_base = rmse(res.params, Xt, Yt), rmse(base, Xt, Yt)
    print("sinc 11x11 train / 41x41 test, 4 MFs per input (16 rules)")
    print(f"  {'method':<34}{'time [s]':>10}{'test RMSE':>12}{'train RMSE':>12}")
    print(f"  {'VarPro-LM CANFIS (' + str(res.n_iter) + ' iter)':<34}{t_ours:>10.3f}"
          f"{r_ours:>12.5f}{rmse(res.params, X, Y):>12.2e}")
    print(f"  {'classic hybrid LSE+GD (300 ep.)':<34}{t_base:>10.3f}{r_base:>12.5f}"
          f"{rmse(base, X, Y):>12.2e}")
    print(f"  ratio baseline/ours: time {t_base / t_ours:.1f}x, test RMSE {r_base / r_ours:.1f}x"
          "   (published best 0.0065; popular Python ANFIS 0.053)")


def synthetic(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 2))
    Y = np.column_stack([np.sin(2 * X[:, 0]) * np.cos(X[:, 1]),
                         np.tanh(3 * X[:, 0] * X[:, 1]) + 0.3 * X[:, 1] ** 2])
    return X, Y + 0.01 * rng.standard_normal((n, 2))


def bench_large() -> None:
    X, Y = synthetic(60_000)
    mm = jacobians.design_matrix(initial_premises((4, 4), X.min(axis=0), X.max(axis=0)), X)
    t_ls = min(_timed(lambda: np.linalg.lstsq(mm, Y, rcond=None)) for _ in range(3))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        t0 = time.perf_counter()
        res = fit_canfis(X, Y, 4)
        t_fit = time.perf_counter() - t0
    print("\nsynthetic N=60000, d=2, n=4 (16 rules), m=2")
    print(f"  fit_canfis: {t_fit:.2f} s, {res.n_iter} iterations ({res.message})")
    print(f"  one lstsq of the 60000 x 48 design matrix: {t_ls * 1e3:.1f} ms;"
          f" ratio {t_fit / t_ls:.0f}x ({t_fit / t_ls / max(res.n_iter, 1):.1f}x per iteration)")
    for n in (60_000, 600_000):
        X, Y = synthetic(n)
        tracemalloc.start()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            fit_canfis(X, Y, 4, max_iter=3)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        print(f"  peak traced memory, N={n}: {peak / 2**20:.0f} MiB "
              f"(X and Y themselves: {(X.nbytes + Y.nbytes) / 2**20:.0f} MiB)")


def _timed(f: object) -> float:
    t0 = time.perf_counter()
    f()  # type: ignore[operator]
    return time.perf_counter() - t0


if __name__ == "__main__":
    bench_sinc()
    bench_large()
