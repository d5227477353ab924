"""``ebs-surrogate predict``, ``evaluate`` and ``export``: use a trained model file."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .common import (
    PROG,
    add_command,
    add_sample_time,
    check_not_manifest,
    check_out_file,
    positive_float,
    read_all,
)
from .fit_report import excursion_lines, fit_table, limits_line

__all__ = ["register"]


def register(sub: Any) -> None:
    """Add the ``predict``, ``evaluate`` and ``export`` commands to the sub-parsers ``sub``."""
    p = add_command(sub, "predict", _cmd_predict, "free-run prediction of a model over a data file")
    p.add_argument("model", metavar="MODEL.json")
    p.add_argument("data", metavar="DATA", help="data file (CSV or MDF4; an MDF4 file needs "
                   "--resample)")
    p.add_argument("--out", required=True, metavar="PRED.csv",
                   help="prediction file: CSV, or MDF4 for a name ending in .mf4 or .mdf")
    p.add_argument("--clamp", action="store_true", help="clamp inputs to the training range")
    _add_start(p)
    p.add_argument("--resample", type=positive_float, metavar="HZ",
                   help="resample the data to HZ first (at the model's rate)")
    add_sample_time(p)

    p = add_command(sub, "evaluate", _cmd_evaluate, "fit %, RMSE, NRMSE and max error per output")
    p.add_argument("model", metavar="MODEL.json")
    p.add_argument("data", metavar="DATA", help="data file (CSV or MDF4; an MDF4 file needs "
                   "--resample)")
    p.add_argument("--json", metavar="OUT.json", help="also write the metrics as JSON")
    p.add_argument("--clamp", action="store_true", help="clamp inputs to the training range")
    _add_start(p)
    p.add_argument("--resample", type=positive_float, metavar="HZ",
                   help="resample the data to HZ first (at the model's rate)")
    add_sample_time(p)
    p.add_argument("--strict", action="store_true",
                   help="exit 1 if the model's free run on DATA diverges, is worse than the "
                        "ARX or has a negative fit, or training found the model untrustworthy "
                        "(as `train --strict`; a guard that acted and a poor fit are reported, "
                        "not failed)")

    p = add_command(sub, "export", _cmd_export,
                    "export a model file as an FMI 2.0 co-simulation FMU")
    p.add_argument("model", metavar="MODEL.json")
    p.add_argument("--out", required=True, metavar="PLANT.fmu")
    p.add_argument("--runtime", choices=["pythonfmu", "native"], default="pythonfmu",
                   help="pythonfmu (default; needs Python 3.11 + numpy on the target) or native "
                   "(C, binaries for linux64, win64 and darwin64; needs the `native` extra)")


def _add_start(p: argparse.ArgumentParser) -> None:
    from ..identification.evaluation import START_CHOICES

    p.add_argument("--start", choices=START_CHOICES, default=None,
                   help="where the free run starts: record takes the data's first samples "
                        "(as many as the model's largest lag) as the initial state and needs "
                        "the output columns; initial holds the first output samples (or, "
                        "unless the file has every output column, the model's initial "
                        "outputs) before the "
                        "start, as an FMU starts from its <output>_initial values (default: "
                        "record when the file has the output columns, else initial)")


def _read_record(args: argparse.Namespace, model: Any, signals: Sequence[str],
                 optional: Sequence[str] = ()) -> Any:
    """The data file of ``predict`` or ``evaluate``, its signals in the model's units (a
    declared unit of another power of ten converted, one of another quantity refused)."""
    from ..data.house_units import to_units

    [ds] = read_all([args.data], args.resample, args.sample_time, signals, optional)
    return to_units(ds, model.units, str(args.data), whose=" (the model's unit)")


def _require_past_state(args: argparse.Namespace, model: Any, ds: Any) -> None:
    """Refuse a record start on a record no longer than the model's largest lag: its samples
    are all state, none is left to predict."""
    from ..errors import DataError

    st = model.structure
    if st.feeds_back and st.max_lag > 1 and ds.n_samples <= st.max_lag:
        option = "--start record" if args.start else "the record start (the default)"
        raise DataError(
            f"{args.data}: {ds.n_samples} samples; {option} takes the first {st.max_lag} "
            f"(the model's largest lag) as the initial state and needs more; pass "
            "--start initial", argument="data")


def _cmd_predict(args: argparse.Namespace) -> int:
    from ..data import Dataset, require_signals, write_csv, write_mdf
    from ..data.readers import MDF_SUFFIXES
    from ..identification.freerun import free_run_guarded
    from ..identification.modelfile import load_model

    check_out_file(args.out, "--out", (args.model, args.data))
    check_not_manifest(args.out, "--out", [args.data])
    model = load_model(args.model)
    st = model.structure
    ds = _read_record(args, model, st.inputs, optional=st.outputs)
    if args.start == "record":  # asked for: the record must hold the state
        require_signals(ds, st.outputs, argument="--start record", what="--start record "
                        "(the record's first samples are the initial state)")
    if args.start != "initial" and all(s in ds for s in st.outputs):
        _require_past_state(args, model, ds)
    y0 = None
    if args.start == "initial" and all(s in ds for s in st.outputs):
        y0 = ds.matrix(st.outputs)[0]
    Y, flags, guarded = free_run_guarded(model, ds, clamp=args.clamp, y0=y0)
    outs = model.structure.outputs
    pred = Dataset(ds.time, {s: Y[:, j] for j, s in enumerate(outs)},
                   {s: model.units.get(s, "") for s in outs}, name=Path(args.out).stem)
    if Path(args.out).suffix.lower() in MDF_SUFFIXES:
        write_mdf(pred, args.out)  # float64 channels: every bit, as the CSV's exact text
    else:
        write_csv(pred, args.out, exact=True)
    msg = f"wrote {args.out} ({ds.n_samples} samples)"
    if flags.any():
        msg += (f"; the free run's regressors were outside the training range on "
                f"{int(flags.sum())} samples")
    print(msg)
    if guarded.any():
        print(f"WARNING: the free run left the training range: the guard bounded "
              f"it on {int(guarded.sum())} samples")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from ..errors import DataError
    from ..fileio import atomic_write_text
    from ..identification.evaluation import (
        evaluate_model,
        json_safe,
        model_verdicts,
        strict_verdicts,
    )
    from ..identification.modelfile import load_model

    if args.json:
        check_out_file(args.json, "--json", (args.model, args.data))
        check_not_manifest(args.json, "--json", [args.data])
    model = load_model(args.model)
    ds = _read_record(args, model, [*model.structure.inputs, *model.structure.outputs])
    lag = model.structure.max_lag
    if ds.n_samples <= lag:
        raise DataError(f"{args.data}: {ds.n_samples} samples; a model whose largest lag is "
                        f"{lag} is scored from sample {lag} on and needs more",
                        argument="data")
    report = evaluate_model(model, ds, clamp=args.clamp, start=args.start or "record")
    report["model"] = model.name
    # What training found about the model itself holds on any record.
    report["model_verdicts"] = model_verdicts(model.metrics or {})
    print(f"{model.name} on {ds.name} ({ds.n_samples} samples, {_start_text(model, report)}; "
          "fit % = 100 (1 - |y - yhat| / |y - mean y|))")
    for line in fit_table([report], model.units):
        print(line)
    print(f"  {'output':<20} {'RMSE':>10} {'NRMSE':>8} {'max |e|':>10}  (free run)")
    for name, m in report["outputs"].items():
        unit = model.units.get(name, "")
        print(f"  {name:<20} {m['rmse']:10.4g} {m['nrmse']:8.4f} {m['max_abs_error']:10.4g}"
              f"  {unit}")
    if report["extrapolating_fraction"] > 0:
        print(f"  the free run's regressors were outside the training range on "
              f"{100 * report['extrapolating_fraction']:.2f} % of samples; the guard acted on "
              f"{report['guarded_samples']} samples")
    limits = limits_line(model, [report])
    if limits:
        print(f"  {limits}")
    lines = excursion_lines(report)
    if lines:  # the record's measured signals, not the free run: what the data ask of the model
        print(f"  {ds.name}'s own regressors (from its measured signals) go beyond the "
              "training data:")
    for line in lines:
        print(line)
    verdicts = report["model_verdicts"] + report["verdicts"]
    for v in verdicts:
        print(f"WARNING: {v}")
    if args.json:
        atomic_write_text(args.json, json.dumps(json_safe(report), indent=2, sort_keys=True) + "\n")
    failing = strict_verdicts(verdicts)
    if failing and args.strict:
        print(f"{PROG} evaluate: --strict: the model has {len(failing)} warning(s) on {ds.name} "
              "that --strict fails; exit 1", file=sys.stderr)
        return 1
    return 0


def _start_text(model: Any, report: dict[str, Any]) -> str:
    """Where ``evaluate``'s free run started, in words."""
    st = model.structure
    if report["start"] == "initial":
        return "free run from the first sample held (--start initial)"
    if st.feeds_back and st.max_lag > 1:
        return f"free run from the first {st.max_lag} samples (--start record)"
    return "free run from the first sample (--start record)"


def _cmd_export(args: argparse.Namespace) -> int:
    from ..fmu.export import export_model_fmu

    def note(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    path = export_model_fmu(args.model, args.out, runtime=args.runtime, progress=note)
    print(f"wrote {path} ({args.runtime} runtime, validated with fmpy)")
    return 0
