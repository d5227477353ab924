"""The ``ebs-surrogate`` command: a thin argparse layer over the package.

Exit codes: 0 success, 1 a check or regression failed, 2 bad input (one line on stderr naming the
file, column, row or option; no traceback), 130 interrupted (Ctrl-C), 143 terminated (SIGTERM).
An interrupted or terminated command unwinds like an error, so the temporary files of a half-done
write (e.g. an export's hidden build folder beside the FMU) are removed.  A standard output whose
reader has gone (``| head``) does not stop a command: what it still prints is dropped, it
finishes its work, writes its files and exits with its own code.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import signal
import sys
import threading
import traceback
from collections.abc import Iterator, Sequence
from typing import Any

from .. import __version__, interrupts
from ..errors import EbsError
from . import loop, model, train
from .common import PROG, Parser, add_command, error_message, integer

__all__ = ["main", "build_parser"]


def _cmd_generate(args: argparse.Namespace) -> int:
    from ..data import write_csv_set
    from ..fileio import check_writable_dir, ensure_writable_dir, removing_new_folders
    from ..plant import generate_default, generate_ident, generate_steps
    from ..plant.generate import DEFAULT_SETS, IDENT_SETS

    check_writable_dir(args.out, argument="out")  # created once the data are made
    extra: dict[str, Any] = {"seed": args.seed, "generator": f"{PROG} {__version__}"}
    if args.experiment == "ident":
        sets = generate_ident(seed=args.seed)
        extra["experiment"] = "ident"
    else:
        default = generate_default(seed=args.seed)
        sets = {"train": default.pop("train"), "steps": generate_steps(seed=args.seed), **default}
    with removing_new_folders(args.out):  # and the folder, if this run made it
        out = ensure_writable_dir(args.out, argument="out")
        # No half set: the files replace the previous run's together, or none of them does.
        write_csv_set(out, sets, extra=extra)
    total = sum(ds.duration for ds in sets.values())
    print(f"wrote {', '.join(f'{k}.csv' for k in sets)} and manifest.json to {out} "
          f"({total:.0f} s of data)")
    # The files of the other experiment, left from an earlier run: not of this seed or set.
    stale = [f"{k}.csv" for k in dict.fromkeys([*DEFAULT_SETS, "steps", *IDENT_SETS])
             if k not in sets and (out / f"{k}.csv").exists()]
    if stale:
        print(f"{PROG} generate: note: {out} also holds {', '.join(stale)} of an earlier run, "
              "not of this one (manifest.json lists the files written now)", file=sys.stderr)
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from ..reporting.demo import run_demo

    run = run_demo(args.out, seed=args.seed, worker=True)
    print(f"report: {run.report}  (summary: {run.out_dir / 'summary.json'})")
    return run.exit_code


def _cmd_conformance(args: argparse.Namespace) -> int:
    from ..fmu.conformance import run_cli

    return run_cli(args)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``ebs-surrogate`` command."""
    from ..plant.generate import EXPERIMENTS

    parser = Parser(
        prog=PROG,
        description="Brake-actuator surrogates: generate data from the reference brake module, "
        "identify a CANFIS model, export it as an FMI 2.0 co-simulation FMU, and test boost "
        "controllers against it in closed loop.",
        epilog="Exit codes: 0 success, 1 a check, target or regression failed, 2 bad input (one "
        "line on stderr naming the file, column, row or option). 'ebs-surrogate demo' runs the "
        "whole pipeline on built-in data.",
    )
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True

    p = add_command(sub, "generate", _cmd_generate,
            "write train.csv, steps.csv, val1-3.csv and manifest.json from the reference brake "
            "module")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seed", type=integer, default=0, help="random seed (default 0)")
    p.add_argument("--experiment", choices=sorted(EXPERIMENTS), default="default",
                   help="; ".join(f"{k}: {v}" for k, v in EXPERIMENTS.items()))

    train.register(sub)
    model.register(sub)
    loop.register(sub)

    p = add_command(sub, "conformance", _cmd_conformance,
            "FMI 2.0 conformance suite: random legal and illegal call sequences, state, "
            "memory (exit 1 on a violation)")
    from ..fmu.conformance import add_arguments

    add_arguments(p)

    p = add_command(sub, "demo", _cmd_demo,
                    "run the whole pipeline on the reference plant; report in DIR")
    p.add_argument("--out", default="ebs-demo", metavar="DIR", help="default ./ebs-demo")
    p.add_argument("--seed", type=integer, default=0,
                   help="seed of the built-in data, as `generate --seed`, and of the closed loop's "
                        "measurement noise, as `fidelity --seed` (default 0)")
    return parser


def _raise_terminated(signum: int, frame: Any) -> None:
    interrupts.arrived(interrupts.Terminated)
    raise interrupts.Terminated


def _raise_interrupted(signum: int, frame: Any) -> None:
    interrupts.arrived(KeyboardInterrupt)
    raise KeyboardInterrupt


@contextlib.contextmanager
def _signals_unwind() -> Iterator[None]:
    """Inside the block (main thread only), SIGTERM raises :class:`~..interrupts.Terminated`
    and SIGINT ``KeyboardInterrupt``, each recorded in :mod:`..interrupts` first (an FMU's
    Python step that swallows it then cannot hide it); the previous handlers come back after.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    interrupts.clear()
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    previous_int = (signal.signal(signal.SIGINT, _raise_interrupted)
                    if signal.getsignal(signal.SIGINT) is signal.default_int_handler else None)
    try:
        yield
    finally:
        interrupts.clear()  # nothing recorded here may surface after the command
        signal.signal(signal.SIGTERM, previous)
        if previous_int is not None:
            signal.signal(signal.SIGINT, previous_int)


class _ReaderMayLeave:
    """``sys.stdout`` while a command runs: once its reader has gone (a closed pipe, as after
    ``| head -2``), output is dropped instead of raising :class:`BrokenPipeError`, which ended
    the command half-way as bad input (exit 2, ``error: Broken pipe``, no report written)."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream
        self.reader_gone = False

    def write(self, text: str) -> int:
        if not self.reader_gone:
            try:
                return int(self._stream.write(text))
            except BrokenPipeError:
                self._drop()
        return len(text)

    def flush(self) -> None:
        if not self.reader_gone:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._drop()

    def _drop(self) -> None:
        self.reader_gone = True
        # Point the descriptor at the null device: what the stream still buffers, and the
        # interpreter's flush at exit, then go nowhere instead of failing once more.
        with contextlib.suppress(OSError, ValueError, AttributeError):
            null = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(null, self._stream.fileno())
            finally:
                os.close(null)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


@contextlib.contextmanager
def _stdout_reader_may_leave() -> Iterator[None]:
    """Inside the block, ``sys.stdout`` is a :class:`_ReaderMayLeave` (if there is one)."""
    stream = sys.stdout
    if stream is None:
        yield
        return
    sys.stdout = _ReaderMayLeave(stream)
    try:
        yield
    finally:
        sys.stdout = stream


def _report_error(command: str, exc: BaseException) -> int:
    """Print what ended a run that ran out of time before its reports were written (the
    watchdog thread of :mod:`..closedloop.watchdog`); return the exit code."""
    if isinstance(exc, EbsError):
        print(f"{PROG} {command}: error: {error_message(exc)}", file=sys.stderr)
        return 2
    if isinstance(exc, OSError):
        where = f" {exc.filename}" if exc.filename else ""
        print(f"{PROG} {command}: error:{where} {exc.strerror or exc}", file=sys.stderr)
        return 2
    traceback.print_exception(exc)
    return 1


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit code."""
    from ..closedloop import watchdog

    parser = build_parser()
    args = parser.parse_args(argv)
    watchdog.report_error[0] = functools.partial(_report_error, args.command)
    try:
        with _signals_unwind(), _stdout_reader_may_leave():
            return int(args.func(args))
    except interrupts.Terminated:
        print(f"{PROG} {args.command}: terminated", file=sys.stderr)
        return 143
    except EbsError as exc:
        print(f"{PROG} {args.command}: error: {error_message(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:
        where = f" {exc.filename}" if exc.filename else ""
        print(f"{PROG} {args.command}: error:{where} {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG} {args.command}: interrupted", file=sys.stderr)
        return 130
    except MemoryError:
        # Every write is atomic: what ran out of memory leaves no output behind.
        print(f"{PROG} {args.command}: error: out of memory (the data or the model are too "
              "large for this machine)", file=sys.stderr)
        return 2

