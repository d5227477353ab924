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
    from .plant import generate_default, generate_ident

    out = ensure_writable_dir(args.out, option="--out")
    extra: dict[str, Any] = {"seed": args.seed, "generator": f"{PROG} {__version__}"}
    if args.experiment == "ident":
        sets = generate_ident(seed=args.seed)
        extra["experiment"] = "ident"
    else:
        sets = generate_default(seed=args.seed)
    for key, ds in sets.items():
        write_csv(ds, out / f"{key}.csv")
    write_manifest(out, sets, extra=extra)
    total = sum(ds.duration for ds in sets.values())
    print(f"wrote {', '.join(f'{k}.csv' for k in sets)} and manifest.json to {out} "
          f"({total:.0f} s of data)")
    return 0


def _read_all(paths: Sequence[str], rate: float | None,
              sample_time: float | None = None) -> list[Any]:
    from .data import read_dataset

    if not paths:
        return []
    return [read_dataset(p, rate=rate, sample_time=sample_time) for p in paths]


def _mfs_arg(text: str) -> list[int] | str:
    if text.strip() == "auto":
        return "auto"
    values = _int_list(text)
    if any(n < 1 for n in values):
        raise argparse.ArgumentTypeError(f"membership functions must be >= 1, got {text!r}")
    return values


def _ridge_arg(text: str) -> float | str:
    if text.strip() == "gcv":
        return "gcv"
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'gcv' or a number >= 0, got {text!r}") from None
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected 'gcv' or a number >= 0, got {text!r}")
    return value


def _train_structure(args: argparse.Namespace, train: Sequence[Any]) -> tuple[Any, list[int] | None,
                                                                            str, str]:
    """Structure, preset MFs (or None), description and name of a ``train`` call."""
    from .errors import DataError
    from .regressors import PRESETS, add_terms, make_structure, parse_term

    extra = []
    for text in args.term or []:
        try:
            extra.append(parse_term(text))
        except ValueError as exc:
            raise DataError(f"--term: {exc}") from None
    if args.preset is not None:
        if args.inputs or args.outputs:
            raise DataError("--preset: give either --preset or --inputs/--outputs, not both")
        preset = PRESETS[args.preset]
        if preset.servo_error and not train:
            raise DataError("--preset actuator: the term gains are fitted to the data; give --data")
        structure = preset.structure(train)
        n_mfs: list[int] | None = list(preset.n_mfs)
        if extra:
            structure = add_terms(structure, extra)
            n_mfs = None if n_mfs is None else n_mfs + [1] * len(extra)
        return structure, n_mfs, preset.description, args.name or args.preset
    if not args.inputs or not args.outputs:
        raise DataError("--inputs/--outputs: both are needed when no --preset is given")
    structure = make_structure(args.inputs, args.outputs, args.input_lags, args.output_lags)
    if extra:
        structure = add_terms(structure, extra)
    description = f"{', '.join(structure.inputs)} -> {', '.join(structure.outputs)}"
    return structure, None, description, args.name or Path(args.out or "model").stem


def _fit_table(records: Sequence[dict[str, Any]], units: dict[str, str]) -> list[str]:
    """Rows of fits: CANFIS and ARX, free run and one step, per record and output."""
    from .identify import format_fit

    head = (f"  {'data':<14} {'output':<20} {'free run':>9} {'ARX free':>9} "
            f"{'one-step':>9} {'ARX 1-st':>9}  guard")
    lines = [head]
    for rec in records:
        arx = rec.get("arx") or {}
        for name, m in rec["outputs"].items():
            a_free = arx.get("outputs", {}).get(name, {}).get("fit_percent") if arx else None
            a_one = arx.get("one_step", {}).get(name, {}).get("fit_percent") if arx else None
            one = rec.get("one_step", {}).get(name, {}).get("fit_percent")
            lines.append(
                f"  {str(rec['data'])[:14]:<14} {name[:20]:<20} {format_fit(m['fit_percent'])}"
                f" {format_fit(a_free) if arx else '      n/a'} {format_fit(one)}"
                f" {format_fit(a_one) if arx else '      n/a'}  {rec.get('guarded_samples', 0)}"
            )
    return lines


def _cmd_train(args: argparse.Namespace) -> int:
    from .errors import DataError
    from .identify import TrainingSettings, select_mfs, train_model
    from .modelfile import save_model
    from .regressors import RULE_BUDGET, default_mfs

    if args.list_terms and not args.data and args.preset == "actuator":
        raise DataError("--list-terms with --preset actuator needs --data (fitted term gains)")
    if not args.list_terms and not args.data:
        raise DataError("--data: at least one training file is needed")
    if not args.list_terms and not args.out:
        raise DataError("--out: the model file to write is needed")
    if args.out:
        _check_out_file(args.out, "--out")
    train = _read_all(args.data or [], args.resample, args.sample_time)
    structure, n_mfs, description, name = _train_structure(args, train)
    if args.list_terms:
        print(f"regressor terms of this structure ({len(structure.terms)}; --mfs lists one "
              "number per term in this order):")
        defaults = n_mfs or list(default_mfs(structure))
        for i, (term, n) in enumerate(zip(structure.term_names(), defaults, strict=True)):
            print(f"  {i + 1:>3}  {term:<40} default MFs {n}")
        return 0
    val = _read_all(args.validation or [], args.resample, args.sample_time)
    if args.mfs == "auto":
        print(f"choosing MFs per term on {'validation' if val else 'training'} data "
              f"(at most {RULE_BUDGET} rules) ...", file=sys.stderr)

        def report(cand: tuple[int, ...], score: float) -> None:
            print(f"  tried {list(cand)}: mean free-run fit {100 * (1 - score):.2f} %",
                  file=sys.stderr)

        n_mfs = list(select_mfs(train, structure, validation=val, callback=report))
        print(f"--mfs auto chose {','.join(map(str, n_mfs))}", file=sys.stderr)
    elif args.mfs is not None:
        if len(args.mfs) == 1:
            # One number: that many MFs on every term the preset partitions (or on all terms).
            if n_mfs is not None:
                n_mfs = [args.mfs[0] if n > 1 else 1 for n in n_mfs]
            else:
                n_mfs = [args.mfs[0]] * len(structure.terms)
        else:
            n_mfs = list(args.mfs)
            if len(n_mfs) != len(structure.terms):
                raise DataError(
                    f"--mfs: {len(n_mfs)} values for {len(structure.terms)} regressor terms "
                    f"({', '.join(structure.term_names())}); see train --list-terms"
                )
    elif n_mfs is None:
        n_mfs = list(default_mfs(structure))
    settings = TrainingSettings(
        n_mfs=tuple(n_mfs), max_iter=args.max_iter, ridge=args.ridge, focus=args.focus,
        sim_max_iter=args.sim_max_iter, window=args.window,
    )
    focus = settings.resolved_focus(structure)
    bar = _progress(settings.resolved_max_iter(structure), f"training {name} (one-step)")
    sim_bar: list[Any] = []

    def callback(it: int, cost: float, val_cost: float | None) -> None:
        bar.update(1)
        post = {"cost": f"{cost:.4g}"}
        if val_cost is not None:
            post["val"] = f"{val_cost:.4g}"
        bar.set_postfix(post, refresh=False)

    def sim_callback(it: int, cost: float, val_cost: float | None) -> None:
        if not sim_bar:
            bar.close()
            sim_bar.append(_progress(args.sim_max_iter, f"training {name} (free run)"))
        if it > 0:
            sim_bar[0].update(1)
        post = {"cost": f"{cost:.4g}"}
        if val_cost is not None:
            post["val"] = f"{val_cost:.4g}"
        sim_bar[0].set_postfix(post, refresh=False)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        try:
            model, result = train_model(
                train, structure, settings, name=name, validation=val, callback=callback,
                description=description, sim_callback=sim_callback,
            )
        finally:
            bar.close()
            for b in sim_bar:
                b.close()
    for w in caught:
        if issubclass(w.category, ConvergenceWarning):
            print(f"{PROG} train: note: {w.message}", file=sys.stderr)
    save_model(model, args.out)
    fit = model.provenance["fit"]
    how = " (GCV)" if args.ridge == "gcv" else ""
    print(f"{name}: {len(structure.terms)} terms, MFs {','.join(map(str, settings.n_mfs))} "
          f"({model.params.n_rules} rules), {focus} focus, shrinkage {fit['ridge']:.3g}{how}")
    stage = f"one-step fit: {result.message} after {result.n_iter} iterations"
    if focus == "simulation":
        stage += (f"; free-run fit: {result.sim_message} after {fit['sim_n_iter']} iterations, "
                  f"kept iteration {result.best_iter}")
    elif result.best_iter != result.n_iter:
        stage += f", kept iteration {result.best_iter} (lowest free-run/validation error)"
    print(stage)
    print(f"wrote {args.out}")
    for line in _fit_table(model.metrics["training"] + model.metrics["validation"], model.units):
        print(line)
    verdicts = model.metrics.get("verdicts", [])
    for v in verdicts:
        print(f"WARNING: {v}")
    if verdicts and args.strict:
        print(f"{PROG} train: --strict: the model has {len(verdicts)} warning(s); exit 1",
              file=sys.stderr)
        return 1
    return 0


def _check_out_file(path: str, option: str) -> None:
    """Refuse an output path whose folder does not exist, before any work is done."""
    from .errors import DataError

    parent = Path(path).expanduser().resolve().parent
    if not parent.is_dir():
        raise DataError(f"{option}: folder {parent} does not exist")
    if Path(path).is_dir():
        raise DataError(f"{option}: {path} is a folder, expected a file name")


def _cmd_predict(args: argparse.Namespace) -> int:
    from .data import Dataset, read_dataset, write_csv
    from .modelfile import load_model
    from .regressors import free_run_guarded

    _check_out_file(args.out, "--out")
    model = load_model(args.model)
    ds = read_dataset(args.data, rate=args.resample, sample_time=args.sample_time)
    Y, flags, guarded = free_run_guarded(model, ds, clamp=args.clamp)
    outs = model.structure.outputs
    pred = Dataset(ds.time, {s: Y[:, j] for j, s in enumerate(outs)},
                   {s: model.units.get(s, "") for s in outs}, name=Path(args.out).stem)
    write_csv(pred, args.out)
    msg = f"wrote {args.out} ({ds.n_samples} samples)"
    if flags.any():
        msg += f"; regressors outside the training range on {int(flags.sum())} samples"
    print(msg)
    if guarded.any():
        print(f"WARNING: the free run left the training range: the guard bounded "
              f"it on {int(guarded.sum())} samples")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from .data import read_dataset
    from .fileio import atomic_write_text
    from .identify import evaluate_model, json_safe
    from .modelfile import load_model

    if args.json:
        _check_out_file(args.json, "--json")
    model = load_model(args.model)
    ds = read_dataset(args.data, rate=args.resample, sample_time=args.sample_time)
    report = evaluate_model(model, ds, clamp=args.clamp)
    report["model"] = model.name
    print(f"{model.name} on {ds.name} ({ds.n_samples} samples; fit % = 100 (1 - |y - yhat| / "
          "|y - mean y|))")
    for line in _fit_table([report], model.units):
        print(line)
    print(f"  {'output':<20} {'RMSE':>10} {'NRMSE':>8} {'max |e|':>10}  (free run)")
    for name, m in report["outputs"].items():
        unit = model.units.get(name, "")
        print(f"  {name:<20} {m['rmse']:10.4g} {m['nrmse']:8.4f} {m['max_abs_error']:10.4g}"
              f"  {unit}")
    if report["extrapolating_fraction"] > 0:
        print(f"  regressors outside the training range on "
              f"{100 * report['extrapolating_fraction']:.2f} % of samples; the guard acted on "
              f"{report['guarded_samples']} samples")
    for v in report["verdicts"]:
        print(f"WARNING: {v}")
    if args.json:
        atomic_write_text(args.json, json.dumps(json_safe(report), indent=2, sort_keys=True) + "\n")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from .fmu_export import export_model_fmu

    def note(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    path = export_model_fmu(args.model, args.out, runtime=args.runtime, progress=note)
    print(f"wrote {path} ({args.runtime} runtime, validated with fmpy)")
    return 0


def _cmd_closed_loop(args: argparse.Namespace) -> int:
    from .closedloop import run_closed_loop_job

    run = run_closed_loop_job(
        args.plant,
        args.scenario,
        args.out,
        controller=args.controller,
        controller_map=args.controller_map,
        plant_map=args.plant_map,
        baseline=args.baseline,
        update_baseline=args.update_baseline,
        seed=args.seed,
    )
    doc = run.document
    verdict = "PASS" if run.passed else "FAIL"
    print(f"{run.scenario} with {doc['controller']} on {doc['plant']}: {verdict} "
          f"({doc['message']}); results in {run.out_dir}")
    for line in run.failures():
        print(f"  {line}")
    base = doc.get("baseline")
    if isinstance(base, dict):
        state = "updated" if base.get("updated") else (
            "matches" if base.get("passed") else "regressed")
        print(f"  baseline {base.get('file')}: {state}")
    return run.exit_code


def _suite_line(run: Any) -> str:
    """``PASS|FAIL  scenario  ...``: one line per scenario of a suite (details in the reports)."""
    doc = run.document
    parts = []
    if not doc["completed"]:
        parts.append(f"did not complete: {doc['message']}")
    failed = [k for k, v in doc["limits"].items() if not v["pass"]]
    if failed and doc["completed"]:
        parts.append(f"limits failed: {', '.join(failed)}")
    base = doc.get("baseline")
    if isinstance(base, dict) and "checks" in base:
        off = [k for k, c in base["checks"].items() if not c["pass"]]
        parts.append(f"baseline: {len(off)} metric(s) off ({', '.join(off)})" if off
                     else "baseline matches")
    return f"{'PASS' if run.passed else 'FAIL'}  {run.scenario:<20} {'; '.join(parts)}".rstrip()


def _cmd_test(args: argparse.Namespace) -> int:
    from .closedloop import ClosedLoopRun
    from .suite import run_suite

    def progress(run: ClosedLoopRun) -> None:
        print(_suite_line(run), flush=True)

    res = run_suite(
        args.plant, args.controller, args.out,
        scenarios=args.scenario or (), suite_dir=args.suite, baseline=args.baseline,
        junit=args.junit, controller_map=args.controller_map, plant_map=args.plant_map,
        seed=args.seed, plot=args.plots, progress=progress,
    )
    n = len(res.runs)
    print(f"{n} scenario(s) with {args.controller} on {args.plant}: {n - res.n_failed} passed, "
          f"{res.n_failed} failed; summary in {res.out_dir / 'summary.json'}"
          + (f"; JUnit report {res.junit}" if res.junit is not None else ""))
    return res.exit_code


def _cmd_fidelity(args: argparse.Namespace) -> int:
    from .fidelity_job import run_fidelity_job, target_lines

    code = run_fidelity_job(
        args.plant, args.out, reference=args.reference, controller=args.controller,
        scenarios=args.scenario, grid=args.grid, seed=args.seed,
    )
    doc = json.loads((Path(args.out) / "fidelity.json").read_text(encoding="utf-8"))
    for line in target_lines(doc):
        print(line)
    verdict = "all targets met" if code == 0 else "targets missed"
    print(f"{verdict}; table in {Path(args.out) / 'fidelity.md'}, every cell in "
          f"{Path(args.out) / 'fidelity.json'}")
    return code


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import run_demo

    return int(run_demo(args.out, seed=args.seed))


# --------------------------------------------------------------------------- parser


def _closed_loop_options(p: argparse.ArgumentParser) -> None:
    """Options shared by ``closed-loop`` and ``test``."""
    p.add_argument("--plant", required=True, metavar="PLANT.fmu|PLANT.toml|physics")
    p.add_argument("--plant-map", metavar="ROLE=VAR,...",
                   help="plant FMU variables: plunger_cmd=...,actuator_pressure=...,"
                        "actuator_volume=... (units converted from the model description)")
    p.add_argument("--controller", default="nominal",
                   metavar="nominal|detuned|CTRL.fmu|CTRL.toml|module:function",
                   help="controller under test (default nominal)")
    p.add_argument("--controller-map", metavar="ROLE=VAR,...",
                   help="controller FMU variables: ref=...,measured=...,command=... (defaults "
                        "pressure_demand, actuator_pressure, plunger_cmd)")
    p.add_argument("--baseline", nargs="?", const=True, default=None, metavar="DIR|FILE",
                   help="compare with a baseline: alone, the shipped ones (nominal controller, "
                        "physics plant); DIR/<scenario>.json overrides them")
    p.add_argument("--seed", type=int, default=0, help="measurement-noise seed")


def _add_sample_time(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sample-time", type=_positive_float, metavar="SECONDS",
                   help="sample time of CSV files without a `time` column (their rows are "
                        "k * SECONDS); files with one must agree with it")


def _cmd_conformance(args: argparse.Namespace) -> int:
    from .fmu_conformance import run_cli

    return run_cli(args)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``ebs-surrogate`` command."""
    from .plant.generate import EXPERIMENTS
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
    p.add_argument("--experiment", choices=sorted(EXPERIMENTS), default="default",
                   help="; ".join(f"{k}: {v}" for k, v in EXPERIMENTS.items()))

    p = add("train", _cmd_train, "identify a CANFIS model from data files")
    p.epilog = (
        "Regressor terms, in order: every --inputs signal with each of --input-lags, then every "
        "--outputs signal with each of --output-lags, then each --term in the order given "
        "(a preset has its own order); --mfs lists one number per term in that order, and "
        "--list-terms prints it. Default --mfs: 2 MFs on the lag-1 terms (outputs first), 1 "
        "on the rest, at most 32 rules."
    )
    p.add_argument("--data", action="append", metavar="FILE",
                   help="training file (CSV or MDF4); repeat for several")
    p.add_argument("--preset", choices=sorted(PRESETS), help="model configuration")
    p.add_argument("--inputs", type=_csv_list, help="input signals, comma-separated")
    p.add_argument("--outputs", type=_csv_list, help="output signals, comma-separated")
    p.add_argument("--input-lags", type=_lag_list, default=[1], help="input lags (default 1)")
    p.add_argument("--output-lags", type=_lag_list, default=[],
                   help="fed-back output lags (default none)")
    p.add_argument("--term", action="append", metavar="EXPR",
                   help="an extra (combined) regressor, e.g. 'y(k-1) - y(k-2)' or "
                        "'u(k-1) - 2.6*y(k-1)'; repeat for several")
    p.add_argument("--list-terms", action="store_true",
                   help="print the regressor terms in order and exit")
    p.add_argument("--mfs", type=_mfs_arg, metavar="N|N,N,...|auto",
                   help="membership functions: one number for every partitioned term, one per "
                        "term, or 'auto' (chosen on validation data within 32 rules)")
    p.add_argument("--focus", choices=["simulation", "prediction"],
                   help="minimise the free-run error (default with fed-back outputs) or the "
                        "one-step error (the only focus of a static map)")
    p.add_argument("--validation", action="append", metavar="FILE",
                   help="validation file (keeps the best parameters); repeat for several")
    p.add_argument("--max-iter", type=int, default=None,
                   help="LM iterations of the one-step fit (default 60; 15 as the start of "
                        "the simulation focus)")
    p.add_argument("--sim-max-iter", type=int, default=20,
                   help="LM iterations of the free-run fit (default 20)")
    p.add_argument("--window", type=int, default=500,
                   help="samples per free-run window of the simulation focus (default 500)")
    p.add_argument("--ridge", type=_ridge_arg, default="gcv", metavar="gcv|X",
                   help="shrinkage of every rule towards the ARX: 'gcv' (default) or a weight; "
                        "0 is plain least squares")
    p.add_argument("--resample", type=_positive_float, metavar="HZ",
                   help="resample every file to this rate")
    _add_sample_time(p)
    p.add_argument("--name", help="model name (default: the preset or the output file stem)")
    p.add_argument("--strict", action="store_true",
                   help="exit 1 if the model diverges, is worse than the ARX, has a negative "
                        "fit, or kept its untrained start")
    p.add_argument("--out", metavar="MODEL.json", help="model file to write")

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
    p.add_argument("--runtime", choices=["pythonfmu", "native"], default="pythonfmu",
                   help="pythonfmu (default; needs Python 3.11 + numpy on the target) or native "
                   "(C, binaries for linux64, win64 and darwin64; needs the `native` extra)")

    p = add("closed-loop", _cmd_closed_loop,
            "run a boost-controller scenario against a plant FMU or the physics plant")
    _closed_loop_options(p)
    p.add_argument("--scenario", required=True, metavar="NAME|FILE.toml")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--update-baseline", action="store_true",
                   help="write this run's metrics as the baseline of --baseline DIR|FILE")

    p = add("test", _cmd_test,
            "run a scenario suite with one controller against one plant; JUnit report for CI")
    _closed_loop_options(p)
    p.add_argument("--scenario", action="append", metavar="NAME|FILE.toml",
                   help="scenario to run; repeat for several (default: all shipped ones)")
    p.add_argument("--suite", metavar="DIR", help="also run every *.toml scenario in DIR")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="summary.json and one results folder per scenario")
    p.add_argument("--junit", metavar="REPORT.xml", help="write a JUnit XML report")
    p.add_argument("--plots", action="store_true",
                   help="also write response.png per scenario (about 1 s each)")

    p = add("fidelity", _cmd_fidelity,
            "surrogate vs reference plant in the loop: scenarios and the envelope grid")
    p.add_argument("--plant", required=True, metavar="SURROGATE.fmu", help="surrogate plant FMU")
    p.add_argument("--reference", default="physics", metavar="physics|REF.fmu",
                   help="reference plant (default: the physics plant)")
    p.add_argument("--controller", default="nominal", help="controller under test")
    p.add_argument("--scenario", action="append", metavar="NAME|FILE.toml",
                   help="scenario (repeatable; default: every shipped scenario)")
    p.add_argument("--grid", choices=["full", "coarse", "none"], default="full",
                   help="envelope grid: full (29 step + 8 ramp cells), coarse (12 + 4), none")
    p.add_argument("--out", required=True, metavar="DIR")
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
