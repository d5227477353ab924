"""Reproduce the paper's study on the reference brake module (or on your own logs).

Trains the paper's CANFIS structure (U1 = pedal_travel, U2 = mc_pressure -> actuator_volume,
actuator_pressure, one-sample delay) with n = 2, 3, 4, 5 Gaussian MFs per input, scores every model
in free run on the three validation sets, and writes the Figures 3-10 analogues and the fit table.

Usage::

    python sims/paper_reproduction.py --out paper-out            # reference plant data
    python sims/paper_reproduction.py --data DIR --out paper-out # DIR/train.csv, DIR/val1..3.csv
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ebs_surrogate.data import read_csv
from ebs_surrogate.fileio import atomic_write_text, ensure_writable_dir
from ebs_surrogate.plant import generate_default
from ebs_surrogate.reporting.paper_plots import write_paper_figures
from ebs_surrogate.reporting.paper_study import fit_table_markdown, run_paper_study


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="paper-out", help="output folder")
    parser.add_argument("--data", help="folder with train.csv, val1.csv, val2.csv, val3.csv")
    parser.add_argument("--seed", type=int, default=0, help="reference-plant seed")
    args = parser.parse_args(argv)
    out = ensure_writable_dir(args.out)
    if args.data:
        folder = Path(args.data)
        sets = {k: read_csv(folder / f"{k}.csv") for k in ("train", "val1", "val2", "val3")}
    else:
        sets = generate_default(seed=args.seed)
    val = {k: v for k, v in sets.items() if k != "train"}
    study = run_paper_study(sets["train"], val, progress=lambda s: print(f"training {s}"))
    write_paper_figures(study, out)
    records = ["train", *val]
    table = fit_table_markdown(study.fits, records, study.outputs)
    atomic_write_text(out / "fit_table.md", table + "\n")
    atomic_write_text(out / "paper_study.json", json.dumps(study.summary(), indent=2) + "\n")
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
