"""Shared pieces of the command line: the parser class, argument types and small helpers."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from ..errors import EbsError
from ..numtext import integer, parse_float, parse_int

__all__ = [
    "PROG", "ARGUMENT_FLAGS", "error_message", "Parser", "add_command", "csv_list", "int_list",
    "lag_list", "positive_float", "int_at_least", "integer",
    "mfs_arg", "ridge_arg", "progress_bar", "check_out_file", "read_all", "add_sample_time",
    "same_file",
]

#: Name of the command in messages.
PROG = "ebs-surrogate"

#: Library argument -> the command-line flag that sets it (see :func:`error_message`).
ARGUMENT_FLAGS: dict[str, str] = {
    "plant": "--plant",
    "plant_map": "--plant-map",
    "controller": "--controller",
    "controller_map": "--controller-map",
    "surrogate_fmu": "--plant",
    "reference": "--reference",
    "suite_dir": "--suite",
    "junit": "--junit",
    "baseline": "--baseline",
    "update_baseline": "--update-baseline",
    "for_writing": "--update-baseline",
    "grid": "--grid",
    "out": "--out",
    "out_dir": "--out",
    "out_path": "--out",
    "runtime": "--runtime",
    "sample_time": "--sample-time",
    "resample": "--resample",
    "rate": "--resample",
    "preset": "--preset",
    "n_mfs": "--mfs",
    "window": "--window",
    "inputs": "--inputs",
    "outputs": "--outputs",
    "seed": "--seed",
}


def error_message(exc: EbsError) -> str:
    """The message of a library error, the argument it names replaced by its flag.

    A library error names the function argument at fault, at the start of the message
    (``plant x.fmu: FMU not found``, with ``exc.argument == "plant"``) or in backticks
    (``... pass `sample_time` in seconds``); on the command line that is
    ``--plant x.fmu: ...`` and ``... pass --sample-time in seconds``.  Messages without a
    known argument are returned as they are.
    """
    text = str(exc)
    name = exc.argument or ""
    flag = ARGUMENT_FLAGS.get(name)
    if not flag:
        return text
    if text.startswith(name) and text[len(name):len(name) + 1] in ("", " ", ":"):
        return flag + text[len(name):]
    return text.replace(f"`{name}`", flag, 1)


class Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line and exit code 2."""

    def error(self, message: str) -> NoReturn:
        """Print ``message`` on one line and exit with code 2."""
        self.exit(2, f"{self.prog}: error: {message}\n")


def add_command(sub: Any, name: str, func: Callable[[argparse.Namespace], int],
                help_: str) -> argparse.ArgumentParser:
    """Add sub-command ``name`` running ``func`` to the sub-parsers ``sub``; return its parser."""
    # argparse %-formats help strings: a literal % must be written %%.
    p = sub.add_parser(name, help=help_.replace("%", "%%"), description=help_)
    p.set_defaults(func=func)
    return p


def csv_list(text: str) -> list[str]:
    """An argparse type: a comma-separated list, each item stripped; none may be empty."""
    items = [t.strip() for t in text.split(",")]
    if not any(items):
        raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}")
    if not all(items):
        raise argparse.ArgumentTypeError(f"empty item in the comma-separated list {text!r}")
    return items


def int_at_least(low: int) -> Callable[[str], int]:
    """An argparse type: an integer ``>= low``."""
    def parse(text: str) -> int:
        try:
            value = parse_int(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        if value < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}")
        return value
    return parse


def int_list(text: str) -> list[int]:
    """An argparse type: comma-separated integers (see :func:`csv_list`)."""
    try:
        values = [parse_int(t) for t in csv_list(text)]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None
    return values


def lag_list(text: str) -> list[int]:
    """An argparse type: comma-separated lags, each ``>= 1``; ``none`` or nothing gives ``[]``."""
    if text.strip() in ("", "none"):
        return []
    lags = int_list(text)
    if min(lags) < 1:
        raise argparse.ArgumentTypeError(f"lags must be >= 1, got {text!r}")
    return lags


def positive_float(text: str) -> float:
    """An argparse type: a number ``> 0``."""
    try:
        value = parse_float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def mfs_arg(text: str) -> list[int] | str:
    """The argparse type of ``--mfs``: ``auto``, or comma-separated integers ``>= 1``."""
    if text.strip() == "auto":
        return "auto"
    values = int_list(text)
    if any(n < 1 for n in values):
        raise argparse.ArgumentTypeError(f"membership functions must be >= 1, got {text!r}")
    return values


def ridge_arg(text: str) -> float | str:
    """The argparse type of ``--ridge``: ``auto``, ``gcv`` or a finite number ``>= 0``."""
    if text.strip() in ("auto", "gcv"):
        return text.strip()
    expected = f"expected 'auto', 'gcv' or a number >= 0, got {text!r}"
    try:
        value = parse_float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(expected) from None
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(expected)
    return value


def progress_bar(total: int, desc: str) -> Any:
    """A tqdm progress bar of ``total`` iterations on stderr, shown only on a terminal."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="it", leave=False, file=sys.stderr,
                disable=None, dynamic_ncols=True)


def check_out_file(path: str, option: str, inputs: Sequence[str | None] = ()) -> None:
    """Refuse an output path whose folder does not exist or cannot be written, or that is one of
    the command's ``inputs`` (writing it would destroy that input), before any work."""
    from ..errors import DataError

    if not path.strip():
        raise DataError(f"{option}: empty file name")
    for source in inputs:
        if source is not None and same_file(path, source):
            raise DataError(f"{option} {path}: is the input file {source}; writing it would "
                            "replace that input, choose another name")
    parent = Path(path).expanduser().resolve().parent
    if not parent.is_dir():
        raise DataError(f"{option}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise DataError(f"{option}: folder {parent} is not writable")
    if Path(path).is_dir():
        raise DataError(f"{option}: {path} is a folder, expected a file name")


def check_not_manifest(path: str, option: str, data: Sequence[str | None]) -> None:
    """Refuse an output path that is the ``manifest.json`` next to a CSV file among ``data``:
    reading that file reads it (units, sample time), so writing it would replace an input,
    or, where there is none yet, make a file of another kind that manifest."""
    from ..data.readers import MANIFEST_NAME
    from ..errors import DataError

    for source in data:
        if source is None or Path(source).suffix.lower() != ".csv":
            continue
        manifest = str(Path(source).expanduser().parent / MANIFEST_NAME)
        if same_file(path, manifest):
            what = ("is the manifest of the input file" if Path(manifest).exists()
                    else "would become the manifest of the input file")
            raise DataError(f"{option} {path}: {what} {source} (its units and sample time); "
                            "choose another name")


def same_file(a: str, b: str) -> bool:
    """Whether paths ``a`` and ``b`` name one file (however spelt, through links too)."""
    pa, pb = Path(a).expanduser(), Path(b).expanduser()
    try:
        if pa.exists() and pb.exists():
            return os.path.samefile(pa, pb)
    except OSError:
        pass
    return pa.resolve() == pb.resolve()


def read_all(paths: Sequence[str], rate: float | None, sample_time: float | None = None,
             signals: Sequence[str] = (), optional: Sequence[str] = ()) -> list[Any]:
    """Read data files (CSV or MDF).

    An MDF file is a store of many channels: of it the ``signals`` the command needs are read
    (a missing one is refused, naming the file and the channel), and those of ``optional`` it
    has; without ``signals`` every channel of a known signal name.  Of a CSV file the columns
    of ``signals`` and ``optional`` are parsed (the others, text or empty, refuse nothing), and
    the command names a missing one by its option.  What reading did to a file that the
    user should hear of (a gap that resampling bridged) is printed as a WARNING line.
    """
    from ..data import read_dataset

    keep = {*signals, *optional} if signals else None  # of a CSV file: the columns parsed
    out = [read_dataset(p, rate=rate, sample_time=sample_time,
                        channels=_mdf_channels(p, signals, optional), keep=keep) for p in paths]
    for ds in out:
        for note in ds.notes:  # e.g. a gap --resample bridged by a straight line
            print(f"WARNING: {note}")
    return out


def _mdf_channels(path: str, signals: Sequence[str], optional: Sequence[str]
                  ) -> list[str] | None:
    from ..data.io_mdf import list_channels
    from ..data.readers import MDF_SUFFIXES

    if not signals or Path(path).suffix.lower() not in MDF_SUFFIXES:
        return None
    wanted = list(dict.fromkeys(signals))
    if optional:
        available = set(list_channels(Path(path)))
        wanted += [s for s in dict.fromkeys(optional) if s in available and s not in wanted]
    return wanted


def add_sample_time(p: argparse.ArgumentParser) -> None:
    """Add ``--sample-time`` (of CSV files without a ``time`` column) to the parser ``p``."""
    p.add_argument("--sample-time", type=positive_float, metavar="SECONDS",
                   help="sample time of CSV files without a `time` column (their rows are "
                        "k * SECONDS); files with one must agree with it")
