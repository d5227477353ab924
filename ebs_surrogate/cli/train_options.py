"""What ``train``'s options ask for: the structure, MFs, description and name they give, the
signals to read, and the checks of the records against the structure (naming the option)."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["train_structure", "named_signals", "check_signals", "check_lengths"]


def train_structure(args: argparse.Namespace, train: Sequence[Any]
                    ) -> tuple[Any, list[int] | None, str, str]:
    """Structure, preset MFs (or None), description and name of a ``train`` call."""
    from ..errors import DataError
    from ..identification.regressors import PRESETS, make_structure, parse_term
    from ..runtime.doc_fields import check_model_name

    name = args.name or args.preset or Path(args.out or "model").stem
    try:
        check_model_name(name)
    except ValueError as exc:
        raise DataError(f"--name: {exc}" if args.name else
                        f"--out: {exc} (from the file name; give --name)") from None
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
            structure = _with_terms(structure, extra)
            n_mfs = None if n_mfs is None else n_mfs + [1] * len(extra)
        return structure, n_mfs, preset.description, name
    if not args.inputs or not args.outputs:
        raise DataError("--inputs/--outputs: both are needed when no --preset is given")
    _check_signal_lists(args.inputs, args.outputs)
    if not args.input_lags and not args.output_lags:
        raise DataError("--input-lags/--output-lags: no lags in either; a model needs at "
                        "least one regressor term from them (--term adds to those)",
                        argument="input_lags")
    structure = make_structure(args.inputs, args.outputs, args.input_lags, args.output_lags)
    if extra:
        structure = _with_terms(structure, extra)
    description = f"{', '.join(structure.inputs)} -> {', '.join(structure.outputs)}"
    return structure, None, description, name


def _check_signal_lists(inputs: Sequence[str], outputs: Sequence[str]) -> None:
    """Refuse a signal named twice in --inputs or --outputs, or in both, naming the option."""
    from ..errors import DataError

    for option, names in (("inputs", inputs), ("outputs", outputs)):
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise DataError(f"--{option}: {', '.join(twice)} named twice", argument=option)
    both = [n for n in inputs if n in outputs]
    if both:
        raise DataError(f"--inputs/--outputs: {', '.join(both)} in both; a signal is an "
                        "input or an output, not both", argument="inputs")


def named_signals(args: argparse.Namespace) -> list[str]:
    """The signals the options name (the preset's, or --inputs and --outputs): what to read of
    an MDF file."""
    from ..identification.regressors import PRESETS

    if args.preset is not None:
        return [*PRESETS[args.preset].inputs, *PRESETS[args.preset].outputs]
    return [*(args.inputs or []), *(args.outputs or [])]


def _with_terms(structure: Any, extra: Sequence[Any]) -> Any:
    """``add_terms`` with its errors put on ``--term`` (the terms the user wrote)."""
    from ..errors import DataError
    from ..identification.regressors import add_terms

    try:
        return add_terms(structure, extra)
    except DataError as exc:
        raise DataError(f"--term: {exc}") from None


def check_signals(args: argparse.Namespace, structure: Any, records: Sequence[Any]) -> None:
    """Refuse records that lack a signal of the structure, naming ``--preset`` or the list."""
    from ..data import require_signals

    for ds in records:
        if args.preset is not None:
            require_signals(ds, [*structure.inputs, *structure.outputs], argument="preset",
                            what=f"preset {args.preset}")
        else:
            require_signals(ds, structure.inputs, argument="inputs")
            require_signals(ds, structure.outputs, argument="outputs")


def check_lengths(args: argparse.Namespace, structure: Any, train: Sequence[Any],
                   val: Sequence[Any]) -> None:
    """Refuse a record no longer than the structure's largest lag, naming its option and file:
    its samples are all regressor history, none is a sample to fit or to score."""
    from ..errors import DataError

    lag = structure.max_lag
    for option, paths, records in (("--data", args.data or [], train),
                                   ("--validation", args.validation or [], val)):
        for path, ds in zip(paths, records, strict=True):
            if ds.n_samples <= lag:
                raise DataError(f"{option} {path}: {ds.n_samples} samples; the structure's "
                                f"largest lag is {lag}, and a record needs more samples than "
                                "that", argument=option.lstrip("-"))
