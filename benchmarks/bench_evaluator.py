"""Cost of one CANFIS sample: straight-line Python against numpy, over model sizes.

:class:`ebs_surrogate.runtime.canfis.Evaluator` evaluates a model of at most
``STRAIGHT_LINE_LIMIT`` consequent coefficients (``R m (d + 1)``) by generated straight-line
Python, larger ones by ten numpy calls.  This measures both paths on random models of growing
size, in the same run, so that the limit sits where they cost the same.  Each figure is the
best of ``--rounds`` blocks of ``--samples`` points inside the data box (the common case of a
free run); the paths take turns block by block.

Usage::

    python benchmarks/bench_evaluator.py [--samples 4000] [--rounds 7]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from ebs_surrogate.runtime import canfis

#: (n_mfs per input, outputs): from the ARX baseline to a few hundred rules.
SIZES = [
    ((1, 1, 1), 2),
    ((3, 4, 1), 2),  # the brake actuator's default partition
    ((2, 2, 2, 2), 2),
    ((3, 3, 3), 2),
    ((4, 4, 2), 2),
    ((2, 2, 2, 2, 2), 2),
    ((4, 4, 4), 2),
    ((2, 2, 2, 2, 2, 2), 2),
    ((4, 4, 4, 4), 2),
]


def _params(n_mfs: tuple[int, ...], m: int, seed: int) -> canfis.CanfisParams:
    rng = np.random.default_rng(seed)
    d, r = len(n_mfs), math.prod(n_mfs)
    return canfis.CanfisParams(
        n_mfs=n_mfs,
        centers=tuple(np.linspace(-1.0, 1.0, n) if n > 1 else np.zeros(1) for n in n_mfs),
        log_widths=tuple(np.full(n, math.log(1.5 / n)) for n in n_mfs),
        consequents=rng.normal(size=(r, d + 1, m)),
    )


def _block(fn, xs: list[list[float]]) -> float:
    t = time.perf_counter()
    for x in xs:
        fn(x)
    return time.perf_counter() - t


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=4000)
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args(argv)
    print(f"one sample, us (best of {args.rounds} blocks of {args.samples}); "
          f"STRAIGHT_LINE_LIMIT = {canfis.STRAIGHT_LINE_LIMIT} coefficients")
    print(f"  {'n_mfs':<20} {'rules':>5} {'coeffs':>6} {'straight':>9} {'numpy':>7} "
          f"{'numpy/straight':>15}")
    for k, (n_mfs, m) in enumerate(SIZES):
        params = _params(n_mfs, m, seed=k)
        ev = canfis.Evaluator(params)
        f_straight, f_numpy = canfis._straight_line_function(params), ev._numpy
        assert f_straight is not None
        xs = np.random.default_rng(100 + k).uniform(-1, 1, (args.samples, len(n_mfs))).tolist()
        got = np.array([f_straight(x) for x in xs[:50]])
        want = canfis.forward(params, np.array(xs[:50]))
        assert np.allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
        best_s = best_n = math.inf
        for _ in range(args.rounds):
            best_s = min(best_s, _block(f_straight, xs))
            best_n = min(best_n, _block(f_numpy, xs))
        coeffs = params.n_rules * m * (len(n_mfs) + 1)
        us_s, us_n = best_s / args.samples * 1e6, best_n / args.samples * 1e6
        mark = "" if coeffs <= canfis.STRAIGHT_LINE_LIMIT else "   (numpy used)"
        print(f"  {str(n_mfs):<20} {params.n_rules:>5} {coeffs:>6} {us_s:>9.2f} {us_n:>7.2f} "
              f"{us_n / us_s:>15.2f}{mark}")


if __name__ == "__main__":
    main()
