"""Benchmark: CANFIS (prediction and simulation focus) against the same-regressor ARX in free run.

Run with ``python benchmarks/bench_nonlinear.py`` (options: ``--quick`` for 1/4-length records,
``--seed N``, ``--systems a,b``, ``--partition default|out1|in1``, ``--validation`` to pass the
validation record to training).  The systems are the simulated benchmarks of
``benchmarks/systems.py`` (cascaded tanks with overflow, Silverbox-like Duffing oscillator,
Wiener-Hammerstein, friction drive, two coupled tanks) and of ``benchmarks/systems_more.py``
(two masses with backlash and a hardening spring, and the same two masses linear; a Bouc-Wen
hysteretic oscillator; pH neutralisation with 6 samples of dead time; a furnace with its
temperature in K and a gas pressure in Pa).

Every system gets the same structure -- lags 1 and 2 on every output, and on every input
after the system's dead time (``input_delay``: lags 7 and 8 for ``ph_deadtime``) -- and a
small partition from :func:`partition` (by default the package's own default partition).
Printed per system and focus: the free-run fit on the test record of CANFIS and of the ARX
(the baseline measured in the same run, from the same model file), the difference, the
fit of a linear output-error model (:func:`linear_oe_fits`), the one-step fits, training
time (CANFIS), whether the free run diverged, the samples where the guard
acted, and the verdicts of
:func:`ebs_surrogate.identification.evaluation.evaluate_model`.  The targets of
issue 9: no diverged free run; CANFIS >= ARX - 2 points everywhere, above it on the clearly
nonlinear systems (every system but ``two_mass_linear``).  ``two_mass_linear`` is linear and
exactly of this structure: its linear OE column shows how far the output noise leaves the
windowed output-error fit from the true model's free run (about 93 %).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from systems import SYSTEMS, make_records  # noqa: E402

from ebs_surrogate.identification.evaluation import evaluate_model  # noqa: E402
from ebs_surrogate.identification.identify import TrainingSettings, train_model  # noqa: E402
from ebs_surrogate.identification.regressors import default_mfs, make_structure  # noqa: E402
from ebs_surrogate.runtime.narx import NarxStructure  # noqa: E402

LAGS = (1, 2)


def structure_of(name: str) -> NarxStructure:
    """Lags 1 and 2 on every output and, after the system's dead time, on every input."""
    s = SYSTEMS[name]
    return make_structure(s.inputs, s.outputs, tuple(lag + s.input_delay for lag in LAGS), LAGS)


def partition(structure: NarxStructure, kind: str = "default") -> tuple[int, ...]:
    """MFs per regressor term.

    ``"default"``: the package's default partition
    (:func:`ebs_surrogate.identification.regressors.default_mfs`: 2 MFs on the lag-1 terms,
    outputs first, within the rule budget) -- what ``train`` uses without ``--mfs``;
    ``"out1"``: 2 MFs on every output's lag-1 term only; ``"in1"``: 2 on every input's and
    output's lag-1 term.
    """
    if kind == "default":
        return default_mfs(structure)
    if kind not in ("out1", "in1"):
        raise ValueError(f"unknown partition {kind!r}")
    outs = set(structure.outputs)
    two = outs if kind == "out1" else outs | set(structure.inputs)
    return tuple(2 if (t.signal in two and t.lag == 1 and not t.plus) else 1
                 for t in structure.terms)


def linear_oe_fits(
    name: str, records: tuple[Any, Any, Any], use_validation: bool
) -> list[float]:
    """Test free-run fits of a linear output-error model: one rule, simulation focus.

    A second linear baseline: the ARX is fitted for the one-step error (equation error) and
    its free run suffers from output noise; this one is fitted for the free run, like the
    CANFIS simulation focus, so CANFIS minus this measures what the rules add.
    """
    n_mfs = (1,) * len(structure_of(name).terms)
    return [row["fit"] for row in run_one(name, "simulation", records, n_mfs,
                                          use_validation)["rows"]]


def run_one(
    name: str, focus: str, records: tuple[Any, Any, Any], n_mfs: tuple[int, ...],
    use_validation: bool,
) -> dict[str, Any]:
    """Train one model and score it on the test record; a flat row of the table."""
    train, val, test = records
    st = structure_of(name)
    settings = TrainingSettings(n_mfs=n_mfs, focus=focus)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, result = train_model([train], st, settings, name=name,
                                    validation=[val] if use_validation else [])
    t_train = time.perf_counter() - t0
    rep = evaluate_model(model, test)
    rows = []
    for out in st.outputs:
        rows.append({
            "fit": rep["outputs"][out]["fit_percent"],
            "arx": rep["arx"]["outputs"][out]["fit_percent"],
            "one": rep["one_step"][out]["fit_percent"],
            "arx_one": rep["arx"]["one_step"][out]["fit_percent"],
            "rmse": rep["outputs"][out]["rmse"],
            "arx_rmse": rep["arx"]["outputs"][out]["rmse"],
        })
    return {"system": name, "focus": focus, "outputs": st.outputs, "rows": rows,
            "time": t_train, "diverged": rep["diverged"], "guarded": rep["guarded_samples"],
            "arx_diverged": rep["arx"]["diverged"], "verdicts": rep["verdicts"],
            "kept_start": bool(result.kept_start), "ridge": float(result.ridge),
            "n_rules": int(np.prod(n_mfs))}


def _f(v: float) -> str:
    if np.isnan(v):
        return "       -"
    if not np.isfinite(v):
        return "     div"
    return "  <-1e3 " if v < -1000 else f"{v:8.2f}"


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1/4-length records")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--systems", default=",".join(SYSTEMS))
    ap.add_argument("--partition", default="default", choices=("default", "out1", "in1"))
    ap.add_argument("--validation", action="store_true", help="pass the validation record")
    ap.add_argument("--no-oe", action="store_true", help="skip the linear output-error column")
    args = ap.parse_args(argv)
    scale = 0.25 if args.quick else 1.0
    print(f"CANFIS vs same-regressor ARX, free run on the test record (seed {args.seed}, "
          f"partition {args.partition}, lags {LAGS}, scale {scale}, "
          f"validation {'yes' if args.validation else 'no'})")
    print(f"  {'system':<19}{'output':<8}{'focus':<6}{'rules':>5}{'CANFIS':>8}{'ARX':>8}"
          f"{'diff':>8}{'linOE':>8}{'1-step':>8}{'ARX 1s':>8}{'t [s]':>7}  div  guard  verdicts")
    misses: list[str] = []
    notes: list[str] = []
    for name in args.systems.split(","):
        records = make_records(name, args.seed, scale=scale)
        n_mfs = partition(structure_of(name), args.partition)
        n_out = len(SYSTEMS[name].outputs)
        oe = ([np.nan] * n_out if args.no_oe
              else linear_oe_fits(name, records, args.validation))
        for focus in ("prediction", "simulation"):
            r = run_one(name, focus, records, n_mfs, args.validation)
            for out, row, oe_fit in zip(r["outputs"], r["rows"], oe, strict=True):
                diff = row["fit"] - row["arx"]
                print(f"  {name:<19}{out:<8}{focus[:4]:<6}{r['n_rules']:>5}{_f(row['fit'])}"
                      f"{_f(row['arx'])}{_f(diff)}{_f(oe_fit)}{_f(row['one'])}"
                      f"{_f(row['arx_one'])}"
                      f"{r['time']:>7.1f}  {'YES' if r['diverged'] else 'no ':<5}"
                      f"{r['guarded']:>5}  {len(r['verdicts'])}"
                      f"{' kept-start' if r['kept_start'] else ''}")
                if focus == "simulation" and not diff >= -2.0:
                    misses.append(f"{name}/{out}: CANFIS {row['fit']:.2f} < ARX "
                                  f"{row['arx']:.2f} - 2")
                if focus == "simulation" and SYSTEMS[name].nonlinear and not diff > 0:
                    misses.append(f"{name}/{out}: nonlinear system, CANFIS not above ARX")
            if focus == "simulation" and (r["diverged"] or r["arx_diverged"]):
                misses.append(f"{name}: diverged (CANFIS {r['diverged']}, ARX "
                              f"{r['arx_diverged']})")
            elif r["diverged"]:  # the prediction focus is no default of a NARX structure
                notes.append(f"{name} prediction focus: the CANFIS free run diverged")
            for v in r["verdicts"]:
                print(f"      verdict: {v}")
    print("targets (simulation focus, the default): " + ("all met" if not misses else
                                                          f"{len(misses)} missed"))
    for m in misses:
        print(f"  MISSED {m}")
    for n in notes:
        print(f"  (not a target) {n}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
