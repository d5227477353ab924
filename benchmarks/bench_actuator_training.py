"""Benchmark: ``--preset actuator`` training, simulation focus against prediction focus.

Run with ``python benchmarks/bench_actuator_training.py [--seeds 0,1,2] [--validation]``.

Both fits run in the same process on the same data (``train.csv`` and ``steps.csv`` of
``ebs-surrogate generate`` for each seed, as the demo trains it): the default simulation focus
(one-step start, then output-error LM) and the prediction focus (one-step LM, iterate picked by
free-run error on the training records -- the method before simulation focus existed).
Printed per seed and focus: training time, the ratio of the two, and the free-run fit on
val1-3 of both outputs beside the ARX of the same regressors.  Wall time and the process's CPU
time (the better guide on a loaded machine) are both printed.  The issue's targets: >= 98.5 %
on val1-3 for both outputs; training <= 20 s.  Timed is one training of the preset's structure
(its checked term included); ``train``'s closed-loop check after it, and the second training
when the check drops that term, are not.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

from ebs_surrogate.errors import ConvergenceWarning
from ebs_surrogate.identification.evaluation import evaluate_model
from ebs_surrogate.identification.identify import TrainingSettings, train_model
from ebs_surrogate.identification.regressors import PRESETS
from ebs_surrogate.plant import generate_default, generate_steps


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0", help="comma-separated data seeds (default 0)")
    ap.add_argument("--validation", action="store_true", help="train with --validation val1")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    use_val = bool(args.validation)
    preset = PRESETS["actuator"]
    print(f"--preset actuator, {'with' if use_val else 'without'} --validation val1")
    print(f"  {'seed':>4} {'focus':<11}{'time [s]':>9}{'CPU [s]':>9}{'ratio':>7}   free-run fit % "
          "(pressure/volume; ARX in brackets) on val1, val2, val3")
    for seed in seeds:
        sets = generate_default(seed=seed)
        records = [sets["train"], generate_steps(seed=seed)]
        structure = preset.structure(records)
        times: dict[str, float] = {}
        cpu: dict[str, float] = {}
        for focus in ("prediction", "simulation"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                t0, c0 = time.perf_counter(), time.process_time()
                model, _ = train_model(
                    records, structure, TrainingSettings(n_mfs=preset.n_mfs, focus=focus,
                                                       floors=preset.floors),
                    name="actuator", validation=[sets["val1"]] if use_val else [],
                )
                times[focus] = time.perf_counter() - t0
                cpu[focus] = time.process_time() - c0
            cells = []
            for key in ("val1", "val2", "val3"):
                rep = evaluate_model(model, sets[key])
                fits = [rep["outputs"][o]["fit_percent"] for o in structure.outputs]
                arx = [rep["arx"]["outputs"][o]["fit_percent"] for o in structure.outputs]
                cells.append(f"{fits[0]:.2f}/{fits[1]:.2f} ({arx[0]:.0f}/{arx[1]:.0f})")
            ratio = times[focus] / times["prediction"]
            print(f"  {seed:>4} {focus:<11}{times[focus]:>9.1f}{cpu[focus]:>9.1f}{ratio:>7.2f}   "
                  + ", ".join(cells))


if __name__ == "__main__":
    main(sys.argv[1:])
