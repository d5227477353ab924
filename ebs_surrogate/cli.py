"""The ``ebs-surrogate`` command: a thin argparse layer over the package.

Exit codes: 0 success, 1 a check or regression failed, 2 bad input (one line on stderr naming the
file, column, row or option; no traceback).
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from . import __version__
from .errors import ConvergenceWarning, EbsError

__all__ = ["main", "build_parser"]

PROG = "ebs-surrogate"


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line and exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def _csv_list(text: str) -> list[str]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}")
    return items


def _int_list(text: str) -> list[int]:
    try:
        values = [int(t) for t in _csv_list(text)]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None
    return values


def _lag_list(text: str) -> list[int]:
    if text.strip() in ("", "none"):
        return []
    return _int_list(text)


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def _pct(value: float | None) -> str:
    return "diverged" if value is None else f"{value:.2f} %"


def _progress(total: int, desc: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="it", leave=False, file=sys.stderr,
                disable=None, dynamic_ncols=True)


# --------------------------------------------------------------------------- commands


def _cmd_generate(args: argparse.Namespace) -> int:
    from .data import write_csv, write_manifest
    from .fileio import ensure_writable_dir
    from .plant import generate_default

    out = ensure_writable_dir(args.out, option="--out")
    sets = generate_default(seed=args.seed)
    for key, ds in sets.items():
        write_csv(ds, out / f"{key}.csv")
    write_manifest(out, sets, extra={"seed": args.seed, "generator": f"{PROG} {__version__}"})
    total = sum(ds.duration for ds in sets.values())
    print(f"wrote {', '.join(f'{k}.csv' for k in sets)} and manifest.json to {out} "
          f"({total:.0f} s of data)")
    return 0


def _read_all(paths: Sequence[str], option: str, rate: float | None,
              sample_time: float | None = None) -> list[Any]:
    from .data import read_dataset

    if not paths:
        return []
    return [read_dataset(p, rate=rate, sample_time=sample_time) for p in paths]


def _cmd_train(args: argparse.Namespace) -> int:
    from .errors import DataError
    from .identify import TrainingSettings, train_model
    from .modelfile import save_model
    from .regressors import PRESETS, make_structure

    if args.preset is not None:
        if args.inputs or args.outputs:
            raise DataError("--preset: give either --preset or --inputs/--outputs, not both")
        preset = PRESETS[args.preset]
        structure = None  # needs the training data (fitted gains)
        n_mfs = list(preset.n_mfs)
        description = preset.description
        name = args.name or args.preset
    else:
        if not args.inputs or not args.outputs:
            raise DataError("--inputs/--outputs: both are needed when no --preset is given")
        structure = make_structure(args.inputs, args.outputs, args.input_lags, args.output_lags)
        n_mfs = [4] * len(structure.terms)
        description = (
            f"{', '.join(structure.inputs)} -> {', '.join(structure.outputs)}"
        )
        name = args.name or Path(args.out).stem
    if args.mfs is not None:
        if any(n < 1 for n in args.mfs):
            raise DataError(f"--mfs: membership functions per input must be >= 1, got {args.mfs}")
        if len(args.mfs) == 1:
            # One number: that many MFs on every term the preset partitions (or on all terms).
            n_mfs = [args.mfs[0] if n > 1 or args.preset is None else 1 for n in n_mfs]
        else:
            n_mfs = list(args.mfs)
    train = _read_all(args.data, "--data", args.resample, args.sample_time)
    val = _read_all(args.validation or [], "--validation", args.resample, args.sample_time)
    if structure is None:
        structure = preset.structure(train)
    settings = TrainingSettings(n_mfs=tuple(n_mfs), max_iter=args.max_iter, ridge=args.ridge)
    bar = _progress(args.max_iter, f"training {name}")

    def callback(it: int, cost: float, val_cost: float | None) -> None:
        bar.update(1)
        post = {"cost": f"{cost:.4g}"}
        if val_cost is not None:
            post["val"] = f"{val_cost:.4g}"
        bar.set_postfix(post, refresh=False)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        try:
            model, result = train_model(
                train, structure, settings, name=name, validation=val, callback=callback,
                description=description,
            )
        finally:
            bar.close()
    for w in caught:
        if issubclass(w.category, ConvergenceWarning):
            print(f"{PROG} train: note: {w.message}", file=sys.stderr)
    save_model(model, args.out)
    kept = ""
    if result.best_iter != result.n_iter:
        kept = f", kept iteration {result.best_iter} (lowest free-run/validation error)"
    print(f"{result.message} after {result.n_iter} iterations{kept}; wrote {args.out}")
    for rec in model.metrics["training"] + model.metrics["validation"]:
        fits = ", ".join(f"{k} {_pct(v['fit_percent'])}" for k, v in rec["outputs"].items())
        print(f"  free-run fit on {rec['data']}: {fits}")
    return 0


def _cmd_predict(args: argparse.Namespace) -> int:
    from .data import Dataset, read_dataset, write_csv
    from .modelfile import load_model
    from .regressors import free_run

    model = load_model(args.model)
    ds = read_dataset(args.data, rate=args.resample, sample_time=args.sample_time)
    Y, flags = free_run(model, ds, clamp=args.clamp)
    outs = model.structure.outputs
    pred = Dataset(ds.time, {s: Y[:, j] for j, s in enumerate(outs)},
                   {s: model.units.get(s, "") for s in outs}, name=Path(args.out).stem)
    write_csv(pred, args.out)
    msg = f"wrote {args.out} ({ds.n_samples} samples)"
    if flags.any():
        msg += f"; inputs outside the training range on {int(flags.sum())} samples"
    print(msg)
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from .data import read_dataset
    from .fileio import atomic_write_text
    from .identify import evaluate_model, json_safe
    from .modelfile import load_model

    model = load_model(args.model)
    ds = read_dataset(args.data, rate=args.resample, sample_time=args.sample_time)
    report = evaluate_model(model, ds, clamp=args.clamp)
    report["model"] = model.name
    print(f"{model.name} on {ds.name} (free run, {ds.n_samples} samples)")
    print(f"  {'output':<20} {'fit %':>8} {'RMSE':>10} {'NRMSE':>8} {'max |e|':>10}")
    for name, m in report["outputs"].items():
        unit = model.units.get(name, "")
        print(f"  {name:<20} {m['fit_percent']:8.2f} {m['rmse']:10.4g} {m['nrmse']:8.4f} "
              f"{m['max_abs_error']:10.4g}  {unit}")
    if report["diverged"]:
        print("  the free run diverged (non-finite outputs); try --clamp or another structure")
    if report["extrapolating_fraction"] > 0:
        print(f"  inputs outside the training range on "
              f"{100 * report['extrapolating_fraction']:.2f} % of samples")
    if args.json:
        atomic_write_text(args.json, json.dumps(json_safe(report), indent=2, sort_keys=True) + "\n")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from .fmu_export import export_model_fmu

    path = export_model_fmu(args.model, args.out)
    print(f"wrote {path} (validated with fmpy)")
    return 0


def _cmd_closed_loop(args: argparse.Namespace) -> int:
    from .closedloop import run_closed_loop_job

    code = int(
        run_closed_loop_job(
            args.plant,
            args.scenario,
            args.out,
            controller=args.controller,
            baseline=args.baseline,
            update_baseline=args.update_baseline,
            seed=args.seed,
        )
    )
    _print_closed_loop(Path(args.out) / "metrics.json")
    return code


def _print_closed_loop(path: Path) -> None:
    """One line per verdict of a closed-loop run (from its metrics.json)."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return
    verdict = "PASS" if doc.get("passed") else "FAIL"
    print(f"{doc.get('scenario')} with {doc.get('controller')} on {doc.get('plant')}: "
          f"{verdict} ({doc.get('message')}); results in {path.parent}")
    for name, lim in doc.get("limits", {}).items():
        if not lim.get("pass"):
            bounds = f"[{lim.get('min')}, {lim.get('max')}]"
            print(f"  limit {name}: {lim.get('value')} outside {bounds}")
    base = doc.get("baseline")
    if isinstance(base, dict):
        failed = [k for k, c in base.get("checks", {}).items() if not c.get("pass")]
        state = "matches" if base.get("passed") else f"regressed in {', '.join(failed)}"
        print(f"  baseline {base.get('file')}: {state}")


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    return int(run_demo(args.out, seed=args.seed))


# --------------------------------------------------------------------------- parser


def _add_sample_time(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sample-time", type=_positive_float, metavar="SECONDS",
                   help="sample time of CSV files without a `time` column (their rows are "
                        "k * SECONDS); files with one must agree with it")


def _cmd_conformance(args: argparse.Namespace) -> int:
    from .fmu_conformance import run_cli

    return run_cli(args)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``ebs-surrogate`` command."""
    from .regressors import PRESETS

    parser = _Parser(prog=PROG, description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    def add(name: str, func: Callable[[argparse.Namespace], int], help_: str) -> Any:
        # argparse %-formats help strings: a literal % must be written %%.
        p = sub.add_parser(name, help=help_.replace("%", "%%"), description=help_)
        p.set_defaults(func=func)
        return p

    p = add("generate", _cmd_generate,
            "write train.csv, val1-3.csv and manifest.json from the reference brake module")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")

    p = add("train", _cmd_train, "identify a CANFIS model from data files")
    p.add_argument("--data", action="append", required=True, metavar="FILE",
                   help="training file (CSV or MDF4); repeat for several")
    p.add_argument("--preset", choices=sorted(PRESETS), help="model configuration")
    p.add_argument("--inputs", type=_csv_list, help="input signals, comma-separated")
    p.add_argument("--outputs", type=_csv_list, help="output signals, comma-separated")
    p.add_argument("--input-lags", type=_lag_list, default=[1], help="input lags (default 1)")
    p.add_argument("--output-lags", type=_lag_list, default=[],
                   help="fed-back output lags (default none)")
    p.add_argument("--mfs", type=_int_list,
                   help="membership functions per input: one number, or one per regressor term")
    p.add_argument("--validation", action="append", metavar="FILE",
                   help="validation file (keeps the best parameters); repeat for several")
    p.add_argument("--max-iter", type=int, default=60, help="LM iterations (default 60)")
    p.add_argument("--ridge", type=float, default=0.0, help="ridge penalty (default 0)")
    p.add_argument("--resample", type=_positive_float, metavar="HZ",
                   help="resample every file to this rate")
    _add_sample_time(p)
    p.add_argument("--name", help="model name (default: the preset or the output file stem)")
    p.add_argument("--out", required=True, metavar="MODEL.json", help="model file to write")

    p = add("predict", _cmd_predict, "free-run prediction of a model over a data file")
    p.add_argument("model", metavar="MODEL.json")
    p.add_argument("data", metavar="DATA.csv")
    p.add_argument("--out", required=True, metavar="PRED.csv")
    p.add_argument("--clamp", action="store_true", help="clamp inputs to the training range")
    p.add_argument("--resample", type=_positive_float, metavar="HZ")
    _add_sample_time(p)

    p = add("evaluate", _cmd_evaluate, "fit %, RMSE, NRMSE and max error per output")
    p.add_argument("model", metavar="MODEL.json")
    p.add_argument("data", metavar="DATA.csv")
    p.add_argument("--json", metavar="OUT.json", help="also write the metrics as JSON")
    p.add_argument("--clamp", action="store_true", help="clamp inputs to the training range")
    p.add_argument("--resample", type=_positive_float, metavar="HZ")
    _add_sample_time(p)

    p = add("export", _cmd_export, "export a model file as an FMI 2.0 co-simulation FMU")
    p.add_argument("model", metavar="MODEL.json")
    p.add_argument("--out", required=True, metavar="PLANT.fmu")

    p = add("closed-loop", _cmd_closed_loop,
            "run a boost-controller scenario against a plant FMU or the physics plant")
    p.add_argument("--plant", required=True, metavar="PLANT.fmu|physics")
    p.add_argument("--scenario", required=True, metavar="NAME|FILE.toml")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--controller", default="nominal", choices=["nominal", "detuned"])
    p.add_argument("--baseline", nargs="?", const="sims/baselines", default=None,
                   metavar="DIR|FILE",
                   help="compare metrics with a baseline file, or DIR/<scenario>.json "
                        "(default DIR: sims/baselines)")
    p.add_argument("--update-baseline", action="store_true", help="rewrite the baseline")
    p.add_argument("--seed", type=int, default=0, help="measurement-noise seed")

    p = add("conformance", _cmd_conformance,
            "FMI 2.0 conformance suite: random legal and illegal call sequences, state, "
            "memory (exit 1 on a violation)")
    from .fmu_conformance import add_arguments

    add_arguments(p)

    p = add("demo", _cmd_demo, "run the whole pipeline on the reference plant; report in DIR")
    p.add_argument("--out", default="ebs-demo", metavar="DIR", help="default ./ebs-demo")
    p.add_argument("--seed", type=int, default=0)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except EbsError as exc:
        print(f"{PROG} {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        where = f" {exc.filename}" if exc.filename else ""
        print(f"{PROG} {args.command}: error:{where} {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG} {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
