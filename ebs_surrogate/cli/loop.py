"""``ebs-surrogate closed-loop``, ``test`` and ``fidelity``: the controller in the loop."""

from __future__ import annotations

import argparse
import functools
from pathlib import Path
from typing import Any

from .common import add_command, integer

__all__ = ["register"]


#: Said when a plant FMU set its ``extrapolating`` output during a run.
EXTRAPOLATED = ("the plant FMU extrapolated in this run (its regressors left the training range, "
                "e.g. a pressure above the highest one in its training data): the result there is "
                "not backed by data")
#: Said when a run's demand went above the highest pressure of the plant model's training data.
BEYOND_DATA = ("the demand went above the highest pressure of the plant model's training data "
               "({top:.1f} bar): the result there is not backed by data, even where the FMU did "
               "not say it extrapolated")


def register(sub: Any) -> None:
    """Add the ``closed-loop``, ``test`` and ``fidelity`` commands to the sub-parsers ``sub``."""
    p = add_command(sub, "closed-loop", _cmd_closed_loop,
            "run a boost-controller scenario against a plant FMU or the physics plant")
    closed_loop_options(p)
    p.add_argument("--scenario", required=True, metavar="NAME|FILE.toml")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--update-baseline", action="store_true",
                   help="write this run's metrics as the baseline of --baseline DIR|FILE")
    add_timeout(p, "fails (exit 1), with a line naming the FMU and the call it was in; the "
                "files are written")

    p = add_command(sub, "test", _cmd_test,
            "run a scenario suite with one controller against one plant; JUnit report for CI")
    closed_loop_options(p)
    p.add_argument("--scenario", action="append", metavar="NAME|FILE.toml",
                   help="scenario to run; repeat for several (default: all shipped ones)")
    p.add_argument("--suite", metavar="DIR", help="also run every *.toml scenario in DIR")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="summary.json and one results folder per scenario")
    p.add_argument("--junit", metavar="REPORT.xml", help="write a JUnit XML report")
    p.add_argument("--update-baseline", action="store_true",
                   help="write each completed scenario's metrics as its baseline in "
                        "--baseline DIR (DIR/<scenario>.json; tolerances of a file replaced "
                        "are kept) instead of comparing")
    p.add_argument("--plots", action="store_true",
                   help="also write response.png per scenario (about 1 s each)")
    add_timeout(p, "fails, with a line naming the FMU and the call it was in, and the later "
                "scenarios are not run (the FMU cannot be called again); every report is "
                "written")

    p = add_command(sub, "fidelity", _cmd_fidelity,
            "surrogate vs reference plant in the loop: scenarios and the envelope grid")
    p.add_argument("--plant", required=True, metavar="SURROGATE.fmu", help="surrogate plant FMU")
    p.add_argument("--reference", default="physics", metavar="physics|REF.fmu|PLANT.toml",
                   help="reference plant (default: the physics plant); a plant file maps the "
                        "variables of an FMU of other names")
    p.add_argument("--controller", default="nominal",
                   metavar="nominal|detuned|CTRL.fmu|CTRL.toml|module:function",
                   help="controller under test, in both loops (default nominal); one with a "
                        "sample time of its own runs every case at it")
    p.add_argument("--controller-map", metavar="ROLE=VAR,...",
                   help="controller FMU variables: ref=...,measured=...,command=... (defaults "
                        "pressure_demand, actuator_pressure, plunger_cmd)")
    p.add_argument("--scenario", action="append", metavar="NAME|FILE.toml",
                   help="scenario (repeatable; default: every shipped scenario)")
    p.add_argument("--grid", choices=["full", "coarse", "dense", "none"], default="full",
                   help="envelope grid: full (29 step + 8 ramp cells), coarse (12 + 4), dense "
                   "(100 + 8: every 20 bar from 0 to 180 to every 20 bar from 10 to 190), none")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--seed", type=integer, default=0, help="measurement-noise seed")
    add_timeout(p, "(of either plant) does not complete, with a line naming the FMU and the "
                "call it was in, and the later runs are not run; the files are written")


def add_timeout(p: argparse.ArgumentParser, after: str) -> None:
    """``--timeout SECONDS``: the wall-clock limit of each scenario run."""
    from ..closedloop.watchdog import ALLOWANCE, DEFAULT_LIMIT, PER_SIMULATED_SECOND

    p.add_argument("--timeout", type=_timeout, default=DEFAULT_LIMIT, metavar="SECONDS",
                   help=f"wall-clock limit of each scenario run, in s (default {ALLOWANCE:g} s "
                        f"+ {PER_SIMULATED_SECOND:g} s per second of the scenario, e.g. "
                        f"{DEFAULT_LIMIT.seconds(10.0):g} s for the 10 s hold_50bar; 0: no "
                        f"limit); a run that exceeds it {after}")


def _timeout(text: str) -> Any:
    from ..closedloop.watchdog import parse_timeout

    try:
        return parse_timeout(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def closed_loop_options(p: argparse.ArgumentParser) -> None:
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
    p.add_argument("--seed", type=integer, default=0, help="measurement-noise seed")


def _cmd_closed_loop(args: argparse.Namespace) -> int:
    from ..closedloop.job import run_closed_loop_job

    return _closed_loop_lines(run_closed_loop_job(
        args.plant,
        args.scenario,
        args.out,
        controller=args.controller,
        controller_map=args.controller_map,
        plant_map=args.plant_map,
        baseline=args.baseline,
        update_baseline=args.update_baseline,
        seed=args.seed,
        timeout=args.timeout,
        done=_closed_loop_lines,
    ))


def _closed_loop_lines(run: Any) -> int:
    """Print the verdict of a ``closed-loop`` run and its details; return the exit code."""
    doc = run.document
    verdict = "PASS" if run.passed else "FAIL"
    print(f"{run.scenario} with {doc['controller']} on {doc['plant']}: {verdict} "
          f"({doc['message']}); results in {run.out_dir}")
    for line in run.failures():
        print(f"  {line}")
    t = run.result.time
    simulated = float(t[-1] + (t[1] - t[0])) if t.size > 1 else 0.0
    if run.wall_time and simulated > 0:
        print(f"  {simulated:.3g} s simulated in {run.wall_time:.3g} s "
              f"({_two_digits(simulated / run.wall_time)}x real time)")
    own = doc.get("info", {}).get("scenario_sample_time")
    if own is not None:
        ts = f"{doc['sample_time']:g} s"
        print(f"  run at the controller's sample time {ts}, not the scenario's {own:g} s "
              f"(rows of result.csv, metrics and delay_samples at {ts})")
    base = doc.get("baseline")
    if isinstance(base, dict):
        if "updated" in base:
            state = "updated" if base["updated"] else str(base.get("message", "not updated"))
        else:
            state = "matches" if base.get("passed") else "regressed"
        print(f"  baseline {base.get('file')}: {state}")
    if run.plot_error is not None:
        print(f"WARNING: {run.plot_error}")
    if doc.get("info", {}).get("extrapolated"):
        print(f"WARNING: {EXTRAPOLATED}")
    top = doc.get("info", {}).get("demand_beyond_data")
    if top is not None:
        print(f"WARNING: {BEYOND_DATA.format(top=top)}")
    return run.exit_code


def _two_digits(x: float) -> str:
    """``x`` to 2 significant digits without an exponent (``0.46``, ``14``, ``1200``)."""
    return f"{float(f'{x:.2g}'):g}" if abs(x) < 1e6 else f"{x:.2g}"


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
    elif isinstance(base, dict) and "updated" in base:
        parts.append(f"baseline {base['file']} written" if base["updated"]
                     else f"baseline {base['file']} {base['message']}")
    own = doc.get("info", {}).get("scenario_sample_time")
    if own is not None:
        parts.append(f"at the controller's {doc['sample_time']:g} s (the scenario's: {own:g} s)")
    if doc.get("info", {}).get("extrapolated"):
        parts.append("the plant extrapolated")
    if doc.get("info", {}).get("demand_beyond_data") is not None:
        parts.append(f"the demand went above the plant's training data "
                     f"({doc['info']['demand_beyond_data']:.1f} bar)")
    if run.plot_error is not None:
        parts.append(run.plot_error)
    return f"{'PASS' if run.passed else 'FAIL'}  {run.scenario:<20} {'; '.join(parts)}".rstrip()


def _cmd_test(args: argparse.Namespace) -> int:
    from ..closedloop.job import ClosedLoopRun
    from ..closedloop.suite import SuiteResult, run_suite

    def progress(run: ClosedLoopRun) -> None:
        print(_suite_line(run), flush=True)

    def done(res: SuiteResult) -> int:
        n = len(res.runs)
        print(f"{n} scenario(s) with {args.controller} on {args.plant}: {n - res.n_failed} "
              f"passed, {res.n_failed} failed; summary in {res.out_dir / 'summary.json'}"
              + (f"; JUnit report {res.junit}" if res.junit is not None else ""))
        return res.exit_code

    return done(run_suite(
        args.plant, args.controller, args.out,
        scenarios=args.scenario or (), suite_dir=args.suite, baseline=args.baseline,
        junit=args.junit, controller_map=args.controller_map, plant_map=args.plant_map,
        update_baseline=args.update_baseline, seed=args.seed, plot=args.plots,
        progress=progress, timeout=args.timeout, done=done,
    ))


def _cmd_fidelity(args: argparse.Namespace) -> int:
    from ..closedloop.fidelity_job import run_fidelity_job

    return _fidelity_lines(run_fidelity_job(
        args.plant, args.out, reference=args.reference, controller=args.controller,
        controller_map=args.controller_map, scenarios=args.scenario, grid=args.grid,
        seed=args.seed, timeout=args.timeout,
        done=functools.partial(_fidelity_lines, out=args.out),
    ), out=args.out)


def _fidelity_lines(run: Any, *, out: str) -> int:
    """Print the targets of a ``fidelity`` run and where its files are; return the exit code."""
    from ..closedloop.fidelity_job import target_lines

    own = run.doc.get("scenario_sample_time")
    if own is not None:
        print(f"every run at the controller's sample time {run.doc['sample_time']:g} s, not "
              f"the scenarios' {own:g} s")
    for line in target_lines(run.doc):
        print(line)
    for line in run.doc.get("figure_errors", []):
        print(f"WARNING: {line}")
    code = run.exit_code
    verdict = "all targets met" if code == 0 else "targets missed"
    print(f"{verdict}; table in {Path(out) / 'fidelity.md'}, every cell in "
          f"{Path(out) / 'fidelity.json'}")
    return code
