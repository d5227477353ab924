"""FMI 2.0 co-simulation conformance suite for any FMU (fmpy host, one subprocess per batch).

Usage::

    python -m ebs_surrogate.fmu.conformance X.fmu [Y.fmu ...] [--episodes 300] [--seed 0]

Every FMU is read from its ``modelDescription.xml`` (fmpy), so the suite runs against any
co-simulation FMU: the pythonfmu surrogate and physics FMUs of this project as well as a native
one.  An *episode* is one seeded scenario run in a worker subprocess; a crash (the worker dies)
or a hang (no answer within ``--timeout`` seconds) is recorded for that episode and a new worker
takes the next one.  Episode kinds, in turn:

``random``
    a legal random call sequence: setup (random start time), random parameters, inputs around
    their start values and hostile ones (NaN, +-inf, +-1e308, 1e200, far outside), step sizes
    ``Ts``, multiples, tiny, odd and large, time accumulated ``t += h``; after every ``fmi2OK``
    all Real outputs must be finite; after a ``fmi2Discard`` the statuses a master then asks
    (``fmi2Terminated``, ``fmi2LastSuccessfulTime`` = the step's start) must be answered; a
    refused step is followed by a reset or by more steps.  A non-finite input must not stay
    latched: after a step taken or refused with one in force (also a half-sample step from an
    instant, which latches the inputs for the sample under way), with legal inputs set, a step
    of one sample must go through within two tries (``stuck_after_discard``; this goes beyond
    FMI 2.0.5, which leaves ``doStep`` after a Discard to the FMU: it is this project's
    contract that a refused step changes nothing).
``state``
    get/set and serialize/deserialize round trips: the steps after a restore (in the same and in
    a second instance) must repeat bit for bit.
``clock``
    the same inputs stepped with accumulated time and with integer-indexed time ``t0 + i h``
    must give bit-identical outputs.
``reset``
    a sequence after ``fmi2Reset`` must equal the same sequence on a fresh instance.
``pair``
    two instances of the FMU and (when given) one of the next FMU on the command line stepped
    interleaved must each equal a solo run; states of the other FMU must be refused.  The
    partner's own answers (a NaN, a Fatal) are findings of its own report, not of this FMU's.
``illegal``
    illegal calls (wrong state, bad value references and types, bad steps, garbage states).
    Each must be answered with ``fmi2Error`` or ``fmi2Discard``; where the runtime cannot
    (pythonfmu 0.7: accessors and state calls only return OK or Fatal) it must log an error,
    return a finite defined value and change nothing (checked against a reference instance).
    ``doStep`` must always refuse with Discard or Error.

Independently, ``--cycles`` instantiate/free cycles measure the memory growth per cycle (the
Python heap, :data:`MEMORY_LIMIT_KB`, and resident memory beyond it, :data:`RSS_LIMIT_KB`).
``fmi2Fatal`` is a violation everywhere.  Exit code 0 when every FMU passes, 1 on violations,
2 on bad arguments, an FMU the suite cannot run here, or one of which no ``doStep`` went
through in any episode (none of its stepping was checked; 1 if another violation was found).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import FmuError
from ..numtext import integer, number
from .conformance_host import FmuInfo, load_info
from .conformance_worker import Worker

__all__ = ["KINDS", "FmuReport", "run_suite", "main"]

#: Episode kinds, taken in turn.
KINDS = ("random", "state", "clock", "random", "reset", "pair", "illegal", "random")
#: Memory growth per instantiate/free cycle the suite accepts, in kB.
MEMORY_LIMIT_KB = 2.0
#: Resident-memory growth per cycle beyond the Python heap's the suite accepts, in kB: memory
#: the FMU allocates outside the Python heap (``malloc`` in a native FMU) and never frees.  The
#: project's FMUs grow 1.7-3.3 kB per cycle in all (allocator noise); a 64 kB leak, 66.
RSS_LIMIT_KB = 16.0
#: Most ``doStep`` calls of an episode: the state, clock, reset and pair episodes plan their
#: steps as lists (1e9 steps would be tens of GB in the worker), and an episode that runs out of
#: memory or past ``--timeout`` is counted against the FMU (host_exception, hang).
MAX_STEPS = 1_000_000
#: Episodes of one FMU that may hang one after the other before the suite runs no more of its
#: episodes: each costs --timeout seconds, and 300 of them 10 hours at the defaults.
MAX_HANGS_IN_A_ROW = 3
#: Fewest cycles the command line takes for the memory check: the growth measured over fewer
#: still carries start-up allocations (the actuator FMU: 2.4 kB per cycle over 20 cycles, 2.0
#: over 100, 1.8 over 200, 1.6 over 500), and a few cycles would fail an FMU on noise.
MIN_MEMORY_CYCLES = 200


@dataclass
class FmuReport:
    """Summary of the suite for one FMU."""

    path: str
    runtime: str
    episodes: int = 0
    calls: int = 0
    counts: Counter[str] = field(default_factory=Counter)
    violations: list[str] = field(default_factory=list)
    memory_kb_per_cycle: float | None = None
    rss_kb_per_cycle: float | None = None
    exit_codes: Counter[str] = field(default_factory=Counter)
    #: ``doStep`` calls of the FMU under test that returned OK or Warning
    steps_ok: int = 0
    #: Outputs (of any type) the comparisons read
    outputs: int | None = None
    #: Inputs that are not Real: the episodes hold them at their start values
    fixed_inputs: list[str] = field(default_factory=list)

    VIOLATIONS = ("crash", "hang", "fatal", "nan_after_ok", "status_after_discard",
                  "stuck_after_discard",
                  "state_mismatch", "reset_mismatch",
                  "clock_mismatch", "interleave_mismatch", "illegal_accepted", "illegal_status",
                  "illegal_silent", "illegal_changed_state", "host_exception", "memory")

    @property
    def n_violations(self) -> int:
        """The counts of the :attr:`VIOLATIONS` categories, summed."""
        return sum(self.counts[c] for c in self.VIOLATIONS)

    @property
    def unchecked(self) -> str | None:
        """Why the suite checked none of the FMU's stepping (no ``doStep`` went through in any
        episode), else None: its zero counts of mismatches and NaN outputs then mean nothing."""
        if self.episodes == 0 or self.steps_ok > 0:
            return None
        refused = ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items())
                            if k.startswith("doStep "))
        return (f"{self.path}: no doStep went through in {self.episodes} episodes"
                + (f" ({refused})" if refused else "")
                + ": the suite checked none of its stepping")

    def to_dict(self) -> dict[str, Any]:
        """The report as JSON values (``--json``)."""
        return {
            "fmu": self.path, "runtime": self.runtime, "episodes": self.episodes,
            "calls": self.calls, "violations": self.n_violations,
            "counts": dict(sorted(self.counts.items())), "examples": self.violations[:20],
            "memory_kb_per_cycle": self.memory_kb_per_cycle,
            "rss_kb_per_cycle": self.rss_kb_per_cycle,
            "worker_exit_codes": dict(self.exit_codes),
            "steps_ok": self.steps_ok, "unchecked": self.unchecked, "outputs": self.outputs,
            "inputs_not_varied": self.fixed_inputs,
        }


def run_suite(
    fmus: list[str],
    *,
    episodes: int = 300,
    seed: int = 0,
    steps: int = 400,
    cycles: int = 500,
    timeout: float = 120.0,
    per_process: int = 10,
    kinds: tuple[str, ...] = KINDS,
    progress: Callable[[str], None] | None = None,
) -> list[FmuReport]:
    """Run the suite on each FMU; the next FMU in the list is the partner of ``pair`` episodes.

    Parameters
    ----------
    fmus : list of str
        FMU paths.
    episodes : int
        Episodes per FMU (kinds taken in turn from ``kinds``).
    seed : int
        Base seed; episode ``i`` of FMU ``j`` uses ``seed * 1_000_003 + 1000 j + i``.
    steps : int
        ``doStep`` calls per episode (about).
    cycles : int
        Instantiate/free cycles for the memory check (0 skips it).
    timeout : float
        Seconds an episode may take before it counts as a hang.
    per_process : int
        Episodes run by one worker process before a fresh one starts (1: one process each).
    kinds : tuple of str
        Episode kinds to cycle through.
    progress : callable, optional
        Called with a short line after every episode.

    Returns
    -------
    list of FmuReport
    """
    with tempfile.TemporaryDirectory(prefix="ebs-conformance-") as tmp:
        infos = [load_info(p, _extract(p, Path(tmp) / f"fmu{j}")) for j, p in enumerate(fmus)]
        reports = []
        for j, info in enumerate(infos):
            other = infos[(j + 1) % len(infos)] if len(infos) > 1 else None
            reports.append(_run_one(info, other, j, episodes=episodes, seed=seed, steps=steps,
                                    cycles=cycles, timeout=timeout, per_process=per_process,
                                    kinds=kinds, progress=progress))
    return reports


def _extract(path: str, target: Path) -> str:
    from fmpy import extract

    try:
        return str(extract(path, unzipdir=str(target)))
    except Exception as exc:  # a damaged member (bad CRC), a full disk: name this FMU
        raise FmuError(f"{path}: cannot extract the FMU: {exc}") from None


def _run_one(info: FmuInfo, other: FmuInfo | None, j: int, *, episodes: int, seed: int,
             steps: int, cycles: int, timeout: float, per_process: int,
             kinds: tuple[str, ...], progress: Callable[[str], None] | None) -> FmuReport:
    rep = FmuReport(info.path, "pythonfmu" if info.pythonfmu else "native",
                    outputs=len(info.of("output")),
                    fixed_inputs=[v.name for v in info.of("input") if v.type != "Real"])
    worker: Worker | None = None
    used = hangs = 0
    for i in range(episodes):
        if hangs >= MAX_HANGS_IN_A_ROW:
            rep.violations.append(f"stopped after {hangs} hangs in a row: episodes {i} to "
                                  f"{episodes - 1} not run")
            break
        if worker is None or used >= per_process:
            if worker is not None:
                rep.exit_codes[str(worker.stop())] += 1
            worker, used = Worker(info, other), 0
        kind = kinds[i % len(kinds)]
        ep_seed = seed * 1_000_003 + 1000 * j + i
        outcome, answer = worker.ask((kind, ep_seed, steps), timeout)
        used += 1
        rep.episodes += 1
        if outcome == "ok":
            rep.calls += answer.calls
            rep.steps_ok += answer.steps_ok
            rep.counts.update(answer.counts)
            rep.violations.extend(f"episode {i} ({kind}, seed {ep_seed}) {v}"
                                  for v in answer.violations)
            if answer.fatal:  # the worker's FMU state is corrupt: start a fresh process
                worker.kill()
                worker = None
        else:
            rep.counts[outcome] += 1
            rep.violations.append(f"episode {i} ({kind}, seed {ep_seed}): {outcome}"
                                  + (f" (exit code {answer})" if outcome == "crash" else ""))
            worker = None
        hangs = hangs + 1 if outcome == "hang" else 0
        if progress is not None:
            progress(f"{Path(info.path).name}: episode {i + 1}/{episodes} {kind}: {outcome}")
    if worker is not None:
        rep.exit_codes[str(worker.stop())] += 1
    if cycles > 0:
        worker = Worker(info, other)
        # One cycle first, within --timeout: an FMU that hangs in instantiate or free shows as a
        # hang after --timeout seconds, not after the --timeout + cycles the measurement may take.
        outcome, answer = worker.ask(("memory", 1), timeout)
        if outcome == "ok" and not isinstance(answer, str):
            outcome, answer = worker.ask(("memory", cycles), timeout + cycles)
        if outcome == "ok" and isinstance(answer, str):  # "category: what went wrong"
            category = answer.split(":", 1)[0]
            rep.counts[category] += 1
            rep.violations.append(f"memory cycles: {answer}")
            if category == "fatal":
                worker.kill()
            else:
                rep.exit_codes[str(worker.stop())] += 1
        elif outcome == "ok":
            heap, rss = answer
            rep.memory_kb_per_cycle, rep.rss_kb_per_cycle = float(heap), float(rss)
            if heap > MEMORY_LIMIT_KB:
                rep.counts["memory"] += 1
                rep.violations.append(f"memory: Python heap grows {heap:.2f} kB per cycle over "
                                      f"{cycles} cycles (limit {MEMORY_LIMIT_KB} kB)")
            if rss - heap > RSS_LIMIT_KB:
                rep.counts["memory"] += 1
                rep.violations.append(f"memory: resident memory grows {rss:.2f} kB per cycle over "
                                      f"{cycles} cycles, {rss - heap:.2f} kB of it outside the "
                                      f"Python heap (limit {RSS_LIMIT_KB} kB): memory the FMU "
                                      "never frees")
            rep.exit_codes[str(worker.stop())] += 1
        else:
            rep.counts[outcome] += 1
            rep.violations.append(f"memory cycles: {outcome}")
    return rep


def format_report(rep: FmuReport) -> str:
    """Human-readable summary of one FMU."""
    lines = [f"{rep.path} ({rep.runtime}): {rep.episodes} episodes, {rep.calls} checked calls, "
             f"{rep.n_violations} violations"]
    shown = [*FmuReport.VIOLATIONS]
    lines.append("  " + ", ".join(f"{c} {rep.counts[c]}" for c in shown))
    info = {k: v for k, v in sorted(rep.counts.items()) if k not in shown}
    if info:
        lines.append("  answers: " + ", ".join(f"{k} {v}" for k, v in info.items()))
    if rep.memory_kb_per_cycle is not None:
        lines.append(f"  memory per instantiate/free cycle: Python heap "
                     f"{rep.memory_kb_per_cycle:.2f} kB, RSS {rep.rss_kb_per_cycle:.2f} kB")
    if rep.exit_codes:
        lines.append("  worker exit codes: "
                     + ", ".join(f"{k}: {v}" for k, v in sorted(rep.exit_codes.items())))
    lines.extend(f"  ! {v}" for v in rep.violations[:10])
    if rep.outputs == 0:
        lines.append("  note: the FMU has no outputs: the state, clock, reset and interleave "
                     "comparisons and the NaN check had nothing to compare")
    if rep.fixed_inputs:
        names = ", ".join(rep.fixed_inputs[:5]) + (", ..." if len(rep.fixed_inputs) > 5 else "")
        lines.append(f"  note: {len(rep.fixed_inputs)} input(s) not Real ({names}) held at their "
                     "start values: the episodes vary Real inputs only")
    if rep.unchecked:
        lines.append(f"  ! not checked: {rep.unchecked}")
    return "\n".join(lines)


def add_arguments(ap: argparse.ArgumentParser) -> None:
    """Options of the suite (shared by ``python -m`` and the ``conformance`` subcommand)."""
    ap.add_argument("fmus", nargs="+", metavar="FMU", help="FMU files to check")
    ap.add_argument("--episodes", type=integer, default=300, help="episodes per FMU (default 300)")
    ap.add_argument("--seed", type=integer, default=0, help="base seed (default 0)")
    ap.add_argument("--steps", type=integer, default=400, help="doStep calls per episode (400)")
    ap.add_argument("--cycles", type=integer, default=500,
                    help="instantiate/free cycles of the memory check (default 500, at least "
                         f"{MIN_MEMORY_CYCLES}; 0 skips)")
    ap.add_argument("--timeout", type=number, default=120.0,
                    help="seconds before an episode counts as a hang (default 120)")
    ap.add_argument("--per-process", type=integer, default=10,
                    help="episodes per worker process (default 10; 1 isolates every episode)")
    ap.add_argument("--json", metavar="FILE", help="also write the reports as JSON")


def check_arguments(args: argparse.Namespace) -> str | None:
    """Return a one-line error for bad arguments, else None."""
    import zipfile  # noqa: PLC0415

    from .host import declared_fmi_version  # noqa: PLC0415

    for p in args.fmus:
        if Path(p).is_dir():
            return f"{p}: is a folder, expected an FMU file"
        if not Path(p).is_file():
            return f"{p}: no such FMU file"
        if not zipfile.is_zipfile(p):
            return f"{p}: not an FMU (not a zip file)"
        version = declared_fmi_version(p)
        if version is not None and not version.startswith("2."):
            return f"{p}: an FMI {version} FMU; the suite checks FMI 2.0 co-simulation FMUs"
    if args.json is not None:
        out = Path(args.json)
        parent = out.parent if str(out.parent) else Path(".")
        if not args.json.strip() or out.is_dir():
            return f"--json {args.json}: not a file name"
        if not parent.is_dir() or not os.access(parent, os.W_OK):
            return f"--json {args.json}: folder {parent} does not exist or is not writable"
        for p in args.fmus:
            if out.is_file() and os.path.samefile(out, p):
                return (f"--json {args.json}: is the FMU under test; writing the report would "
                        "replace it, choose another name")
    if args.seed < 0:
        return f"--seed {args.seed}: must be a whole number >= 0"
    for name in ("episodes", "steps", "per_process"):
        if getattr(args, name) < 1:
            return f"--{name.replace('_', '-')} must be at least 1"
    if args.steps > MAX_STEPS:
        return (f"--steps {args.steps}: at most {MAX_STEPS} (an episode holds its planned "
                "steps in memory and must end within --timeout)")
    if args.cycles < 0:
        return "--cycles must be >= 0"
    if not (args.timeout > 0 and math.isfinite(args.timeout)):
        return f"--timeout {args.timeout}: must be a finite number of seconds > 0"
    if 0 < args.cycles < MIN_MEMORY_CYCLES:
        return (f"--cycles {args.cycles}: too few for a per-cycle memory figure (at least "
                f"{MIN_MEMORY_CYCLES}; 0 skips the check)")
    return None


#: How the command's errors start, as every other command's do (``ebs-surrogate train: error:``).
_ERROR = "ebs-surrogate conformance: error:"


def run_cli(args: argparse.Namespace) -> int:
    """Run the suite from parsed arguments; print the summary; return the exit code."""
    error = check_arguments(args)
    if error:
        print(f"{_ERROR} {error}", file=sys.stderr)
        return 2
    try:
        reports = run_suite([str(p) for p in args.fmus], episodes=args.episodes,
                            seed=args.seed, steps=args.steps, cycles=args.cycles,
                            timeout=args.timeout, per_process=args.per_process)
    except FmuError as exc:  # an FMU the suite cannot run (it names the file)
        print(f"{_ERROR} {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # an unreadable FMU
        print(f"{_ERROR} {' '.join(args.fmus)}: {exc}", file=sys.stderr)
        return 2
    for rep in reports:
        print(format_report(rep))
    if args.json:
        from ..fileio import atomic_write_text

        atomic_write_text(Path(args.json),
                          json.dumps([r.to_dict() for r in reports], indent=1) + "\n")
    unchecked = [r.unchecked for r in reports if r.unchecked]
    for line in unchecked:
        print(f"{_ERROR} {line}", file=sys.stderr)
    if any(r.n_violations for r in reports):
        return 1
    return 2 if unchecked else 0


def main(argv: list[str] | None = None) -> int:
    """``python -m ebs_surrogate.fmu.conformance``."""
    ap = argparse.ArgumentParser(prog="python -m ebs_surrogate.fmu.conformance",
                                 description=__doc__.splitlines()[0] if __doc__ else None)
    add_arguments(ap)
    return run_cli(ap.parse_args(argv))


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main())
