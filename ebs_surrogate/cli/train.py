"""``ebs-surrogate train``: identify a CANFIS model from data files (the parser and the job).

What the options ask for is worked out in :mod:`.train_options`, the lines printed about the
model in :mod:`.fit_report` (whose :func:`fit_table`, :func:`excursion_lines` and
:func:`fit_stages` are re-exported here).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import warnings
from typing import Any

from ..errors import ConvergenceWarning
from .common import (
    PROG,
    add_command,
    add_sample_time,
    check_not_manifest,
    check_out_file,
    csv_list,
    error_message,
    int_at_least,
    lag_list,
    mfs_arg,
    positive_float,
    progress_bar,
    read_all,
    ridge_arg,
    same_file,
)
from .fit_report import (
    delay_line,
    excursion_lines,
    feedback_line,
    fit_stages,
    fit_table,
    limits_line,
)
from .train_options import check_lengths, check_signals, named_signals, train_structure

__all__ = ["register", "fit_table", "excursion_lines", "fit_stages"]


def register(sub: Any) -> None:
    """Add the ``train`` command to the sub-parsers ``sub``."""
    from ..identification.regressors import PRESETS

    p = add_command(sub, "train", _cmd_train, "identify a CANFIS model from data files")
    p.epilog = (
        "Regressor terms, in order: every --inputs signal with each of --input-lags, then every "
        "--outputs signal with each of --output-lags, then each --term in the order given "
        "(a preset has its own order); --mfs lists one number per term in that order, and "
        "--list-terms prints it. Default --mfs: 2 MFs on each signal's most recent term (lag "
        "1, or an input's dead time; outputs first), 1 on the rest, at most 32 rules."
    )
    p.add_argument("--data", action="append", metavar="FILE",
                   help="training file (CSV or MDF4); repeat for several")
    p.add_argument("--preset", choices=sorted(PRESETS), help="model configuration")
    p.add_argument("--inputs", type=csv_list, help="input signals, comma-separated")
    p.add_argument("--outputs", type=csv_list, help="output signals, comma-separated")
    p.add_argument("--input-lags", type=lag_list, default=[1], help="input lags (default 1)")
    p.add_argument("--output-lags", type=lag_list, default=[],
                   help="fed-back output lags (default none)")
    p.add_argument("--term", action="append", metavar="EXPR",
                   help="an extra (combined) regressor, e.g. 'y(k-1) - y(k-2)' or "
                        "'u(k-1) - 2.6*y(k-1)'; repeat for several")
    p.add_argument("--list-terms", action="store_true",
                   help="print the regressor terms in order and exit")
    p.add_argument("--mfs", type=mfs_arg, metavar="N|N,N,...|auto",
                   help="membership functions: one number for every partitioned term, one per "
                        "term, or 'auto' (chosen on validation data within 32 rules)")
    p.add_argument("--focus", choices=["simulation", "prediction"],
                   help="minimise the free-run error (default with fed-back outputs) or the "
                        "one-step error (the only focus of a static map)")
    p.add_argument("--validation", action="append", metavar="FILE",
                   help="validation file (keeps the best parameters); repeat for several")
    p.add_argument("--max-iter", type=int_at_least(0), default=None,
                   help="LM iterations of the one-step fit (default 60; 15 as the start of "
                        "the simulation focus)")
    p.add_argument("--sim-max-iter", type=int_at_least(0), default=12,
                   help="LM iterations of the free-run fit (default 12)")
    p.add_argument("--window", type=int_at_least(2), default=500,
                   help="samples per free-run window of the simulation focus (default 500)")
    p.add_argument("--no-floors", action="store_true",
                   help="do not estimate output floors (by default an output that no term feeds "
                        "back, such as the actuator's pressure, and a fed-back one a preset "
                        "names, gets the lower limit least squares find on the training free "
                        "run, if a likelihood-ratio test keeps it)")
    p.add_argument("--ridge", type=ridge_arg, default="auto", metavar="auto|gcv|X",
                   help="shrinkage of every rule towards the ARX: 'auto' (default: with the "
                        "simulation focus, the weight whose free run is best on data the fit "
                        "does not see -- the --validation files, else five-fold blocked "
                        "cross-validation of the training data; with the prediction focus "
                        "GCV), 'gcv', or a weight; "
                        "0 is plain least squares")
    p.add_argument("--resample", type=positive_float, metavar="HZ",
                   help="resample every file to this rate")
    add_sample_time(p)
    p.add_argument("--name", help="model name (default: the preset or the output file stem)")
    p.add_argument("--strict", action="store_true",
                   help="exit 1 if the model diverges, is worse than the ARX, has a negative "
                        "fit, kept its untrained start or the ARX, was fitted to fewer samples "
                        "than parameters, or (a plant model) fails its closed-loop check (a "
                        "guard that bounded a run that does not diverge is reported, not "
                        "failed)")
    p.add_argument("--out", metavar="MODEL.json", help="model file to write")


def _cmd_train(args: argparse.Namespace) -> int:
    from threadpoolctl import threadpool_limits

    # One BLAS thread for everything train computes (the fit pins it too): a sum over a record
    # in a threaded BLAS depends on the thread count, and the model file must not.
    with threadpool_limits(limits=1, user_api="blas"):
        return _train(args)


def _train(args: argparse.Namespace) -> int:
    from ..closedloop.checked_fit import fit_checked
    from ..errors import DataError
    from ..identification.evaluation import strict_verdicts
    from ..identification.identify import TrainingSettings, train_model
    from ..identification.mfs_default import (
        MIN_COVERAGE,
        RULE_BUDGET,
        default_mfs,
        resolve_mfs,
        term_coverage,
    )
    from ..identification.mfs_search import select_mfs
    from ..identification.modelfile import save_model
    from ..identification.regressors import PRESETS, stack_matrices

    if args.list_terms and not args.data and args.preset == "actuator":
        raise DataError("--list-terms with --preset actuator needs --data (fitted term gains)")
    if not args.list_terms and not args.data:
        raise DataError("--data: at least one training file is needed")
    if not args.list_terms and not args.out:
        raise DataError("--out: the model file to write is needed")
    if args.out:
        check_out_file(args.out, "--out", [*(args.data or []), *(args.validation or [])])
        check_not_manifest(args.out, "--out", [*(args.data or []), *(args.validation or [])])
    for path in args.validation or []:
        for source in args.data or []:
            if same_file(path, source):
                raise DataError(f"--validation {path}: is also a --data file ({source}); "
                                "validation data must be data the fit does not see")
    for option, paths in (("--data", args.data or []), ("--validation", args.validation or [])):
        for i, path in enumerate(paths):
            for earlier in paths[:i]:
                if same_file(path, earlier):
                    raise DataError(f"{option} {path}: the same file as {option} {earlier}; "
                                    "give each record once (twice would weight it double)")
    signals = named_signals(args)
    train = read_all(args.data or [], args.resample, args.sample_time, signals)
    structure, n_mfs, description, name = train_structure(args, train)
    if args.list_terms:
        print(f"regressor terms of this structure ({len(structure.terms)}; --mfs lists one "
              "number per term in this order):")
        try:
            coverage = term_coverage(stack_matrices(train, structure)[0]) if train else None
        except DataError:  # a record without a signal: the structure's defaults, unshaped
            coverage = None
        defaults = n_mfs or list(default_mfs(structure, coverage=coverage))
        marked = {t.name for t in PRESETS[args.preset].checked_terms} if args.preset else set()
        names = structure.term_names()
        width = max(40, *(len(t) + 1 for t in names))  # a long combined term keeps its column
        for i, (term, n) in enumerate(zip(names, defaults, strict=True)):
            note = " (dropped if the model with it fails the closed-loop check)" \
                if term in marked else ""
            print(f"  {i + 1:>3}  {term:<{width}} default MFs {n}{note}")
        return 0
    val = read_all(args.validation or [], args.resample, args.sample_time, signals)
    check_signals(args, structure, train + val)
    check_lengths(args, structure, train, val)
    sparse_note: str | None = None
    if args.mfs == "auto":
        print(f"choosing MFs per term on {'validation' if val else 'training'} data "
              f"(at most {RULE_BUDGET} rules) ...", file=sys.stderr)

        def report(cand: tuple[int, ...], score: float) -> None:
            print(f"  tried {list(cand)}: mean free-run fit {100 * (1 - score):.2f} %",
                  file=sys.stderr)

        n_mfs = list(select_mfs(train, structure, validation=val, callback=report))
        print(f"--mfs auto chose {','.join(map(str, n_mfs))}", file=sys.stderr)
    elif args.mfs is None and n_mfs is None:
        coverage = term_coverage(stack_matrices(train, structure)[0])
        n_mfs = list(default_mfs(structure, coverage=coverage))
        sparse = [f"{term} ({100 * c:.0f} %)" for term, c, plain, n in zip(
            structure.term_names(), coverage, default_mfs(structure), n_mfs, strict=True)
            if plain > 1 and n == 1 and c < MIN_COVERAGE]
        if sparse:  # printed with the other notes, once the model is written
            sparse_note = (f"note: 1 MF by default on {', '.join(sparse)}: the training "
                           "records fill less than a fifth of its range (a few held levels), "
                           "too little to shape a partition; --mfs gives it more")
    else:
        try:
            n_mfs = list(resolve_mfs(structure, args.mfs, base=n_mfs))
        except DataError as exc:
            raise DataError(f"{error_message(exc)}; see train --list-terms") from None
    settings = TrainingSettings(
        n_mfs=tuple(n_mfs), max_iter=args.max_iter, ridge=args.ridge, focus=args.focus,
        sim_max_iter=args.sim_max_iter, window=args.window,
        floors=False if args.no_floors else PRESETS[args.preset].floors if args.preset else True,
    )
    focus = settings.resolved_focus(structure)
    if args.focus == "simulation" and focus != "simulation":
        print(f"{PROG} train: note: --focus simulation: no output is fed back, so the free run "
              "is the one-step prediction; trained with the prediction focus", file=sys.stderr)
    if focus == "prediction":
        standard = {f.name: f.default for f in dataclasses.fields(TrainingSettings)}
        unused = [f"--{n.replace('_', '-')}" for n in ("sim_max_iter", "window")
                  if getattr(args, n) != standard[n]]
        if unused:
            verb = "applies" if len(unused) == 1 else "apply"
            print(f"{PROG} train: note: {' and '.join(unused)} {verb} to the simulation focus "
                  "only; not used by this prediction-focus fit", file=sys.stderr)

    def train_once(st: Any, mfs: tuple[int, ...]) -> tuple[Any, Any]:
        """One training run of ``st`` with progress bars."""
        bar = progress_bar(settings.resolved_max_iter(st), f"training {name} (one-step)")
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
                sim_bar.append(progress_bar(args.sim_max_iter, f"training {name} (free run)"))
            if it > 0:
                sim_bar[0].update(1)
            post = {"cost": f"{cost:.4g}"}
            if val_cost is not None:
                post["val"] = f"{val_cost:.4g}"
            sim_bar[0].set_postfix(post, refresh=False)

        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", ConvergenceWarning)
                fitted = train_model(
                    train, st, dataclasses.replace(settings, n_mfs=mfs), name=name,
                    validation=val, callback=callback, description=description,
                    sim_callback=sim_callback,
                )
        finally:
            bar.close()
            for b in sim_bar:
                b.close()
        if any(issubclass(w.category, ConvergenceWarning) for w in caught):
            unconverged.append(fitted[1])
        return fitted

    checked = PRESETS[args.preset].checked_terms if args.preset else ()
    unconverged: list[Any] = []  # the fit results whose one-step fit stopped at --max-iter
    kept = fit_checked(train_once, structure, settings.n_mfs, checked)
    model, result, check = kept.model, kept.result, kept.check
    structure, settings = kept.structure, dataclasses.replace(settings, n_mfs=kept.n_mfs)
    if any(r is result for r in unconverged):  # the kept model's fit, not a discarded one
        # the library's warning names its own arguments (max_iter, tol, X_val)
        print(f"{PROG} train: note: the one-step fit stopped after --max-iter "
              f"{settings.resolved_max_iter(structure)} iterations before it converged; raise "
              "--max-iter, use fewer --mfs, or pass --validation to keep the best iteration",
              file=sys.stderr)
    if kept.dropped:
        print(f"{PROG} train: note: the model with {', '.join(kept.dropped)} failed the "
              f"closed-loop check ({kept.because[0]}); trained again without it",
              file=sys.stderr)
    if kept.retained:
        print(f"{PROG} train: note: the model with {', '.join(kept.retained)} failed the "
              f"closed-loop check ({kept.because[0]}); the model trained without it failed it "
              f"in more runs ({kept.without[0]}), so the model with it is kept",
              file=sys.stderr)
    # The notes are worked out before the model is written: nothing after it may fail.
    hints = ([sparse_note, feedback_line(model, train), delay_line(model, train)]
             if args.preset is None else [])
    save_model(model, args.out)
    fit = model.provenance["fit"]
    how = {"GCV": " (GCV)", "free run on unseen data": f" (free run: {fit['chosen_on']})",
           }.get(fit["ridge_rule"], "")
    if fit.get("gcv_because"):
        how = f" (GCV: {fit['chosen_on']} ({fit['gcv_because']}))"
    print(f"{name}: {len(structure.terms)} terms, MFs {','.join(map(str, settings.n_mfs))} "
          f"({model.params.n_rules} rule{'' if model.params.n_rules == 1 else 's'}), "
          f"{focus} focus, shrinkage {fit['ridge']:.3g}{how}")
    less = fit.get("less_shrinkage_ran_away")
    if less:
        print(f"  the weight chosen, {less['chosen']:.3g} (below GCV's {less['gcv']:.3g}), made a "
              f"model that runs away on {', '.join(less['runs_away_on'])}; trained again with "
              f"GCV's weight and the larger ones: {less['kept']:.3g}")
    print(fit_stages(result, fit, focus, "validation records" if val else "training records"))
    if "skipped" not in check:
        print(f"closed loop ({check['controller']} controller, {check['runs']} runs around the "
              f"model): lowest pressure {check['lowest_pressure']:.2f} bar ({check['lowest_run']})"
              + (f"; an output limit held the model in {len(check['limited_runs'])} of them"
                 if check.get("limited_runs") else ""))
    print(f"wrote {args.out}")
    for line in fit_table(model.metrics["training"] + model.metrics["validation"], model.units):
        print(line)
    limits = limits_line(model, model.metrics["training"] + model.metrics["validation"])
    if limits:
        print(limits)
    for rec in model.metrics["validation"]:
        if rec.get("excursions"):
            print(f"  {rec['data']} goes beyond the training data:")
            for line in excursion_lines(rec):
                print(line)
    for hint in hints:
        if hint:
            print(hint)
    verdicts = model.metrics.get("verdicts", [])
    for v in verdicts:
        print(f"WARNING: {v}")
    failing = strict_verdicts(verdicts)
    if failing and args.strict:
        print(f"{PROG} train: --strict: the model has {len(failing)} warning(s) that --strict "
              "fails; exit 1", file=sys.stderr)
        return 1
    return 0
