"""Closed-loop fidelity study: the same controller against the surrogate FMU and the physics plant.

Usage::

    python sims/fidelity_study.py --surrogate PLANT.fmu [--physics physics|FMU] [--out DIR]
                                  [--scenario NAME ...] [--controller nominal]

For every scenario: metrics with both plants side by side, their differences and pass/fail
against the targets (rise time and t90 within 10 %, overshoot within 2 points, RMS tracking error
within 20 % or 0.5 bar); overlay plots ``fidelity_<scenario>.png`` and ``fidelity.json`` in DIR.
Exit status 0 if every target is met, 1 otherwise.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ebs_surrogate.closedloop import fidelity
from ebs_surrogate.errors import EbsError
from ebs_surrogate.scenarios import known_scenarios


def _fmt(value: object) -> str:
    return f"{value:10.4g}" if isinstance(value, float) else f"{value!s:>10s}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="surrogate vs physics plant, in the loop")
    ap.add_argument("--surrogate", required=True, type=Path, help="surrogate plant FMU")
    ap.add_argument("--physics", default="physics", help="physics plant FMU or `physics`")
    ap.add_argument("--out", default=Path("fidelity"), type=Path)
    ap.add_argument("--scenario", action="append", help="scenario (repeatable; default: all)")
    ap.add_argument("--controller", default="nominal")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    try:
        report = fidelity(args.surrogate, args.physics, args.scenario or known_scenarios(),
                          args.out, controller=args.controller, seed=args.seed)
    except EbsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{'scenario':20s} {'metric':12s} {'physics':>10s} {'surrogate':>10s} {'diff':>9s}"
          f" {'bound':>8s}  ok")
    for name, sc in report["scenarios"].items():
        for metric, c in sc["fidelity"].items():
            ok = "yes" if c["pass"] else "NO"
            print(f"{name:20s} {metric:12s} {_fmt(c['physics'])} {_fmt(c['surrogate'])}"
                  f" {_fmt(c['difference'])[1:]} {_fmt(c['bound'])[2:]}  {ok}")
    print("all targets met" if report["passed"] else "some targets missed")
    return 0 if report["passed"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
