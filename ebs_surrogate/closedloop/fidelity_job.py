"""The job behind ``ebs-surrogate fidelity``: run the envelope, write the files, print the table.

Files written to ``out_dir`` (each atomically, once the runs are done):

* ``fidelity.json`` -- every scenario and grid cell with both plants' metrics, the targets and
  the verdict (:func:`ebs_surrogate.closedloop.fidelity.run_fidelity`);
* ``fidelity.md`` -- the scenario table and the grid table;
* ``envelope_steps.png`` / ``envelope_ramps.png`` -- heat maps of the grid;
* ``fidelity_<scenario>.png`` -- reference and surrogate responses overlaid, per scenario.

The files of an earlier run in ``out_dir`` are removed before the runs start
(:func:`remove_earlier_run`).
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from ..fileio import atomic_write_text, check_writable_dir, ensure_writable_dir
from .fidelity import (
    ENVELOPE_TARGETS,
    GRIDS,
    FidelityRun,
    cell_misses,
    check_inputs,
    run_fidelity,
)
from .loop_result import ClosedLoopResult
from .watchdog import TimeLimit

__all__ = ["run_fidelity_job", "write_fidelity", "remove_earlier_run", "scenario_rows",
           "cell_rows", "markdown_table", "SCENARIO_HEAD", "CELL_HEAD"]

#: Columns of :func:`scenario_rows`.
SCENARIO_HEAD = ["scenario", "rise time [ms]", "t90 [ms]", "overshoot [%]", "RMS error [bar]",
                 "min p [bar]", "limits (ref.)", "limits (surr.)", "fidelity"]
#: Columns of :func:`cell_rows`.
CELL_HEAD = ["cell", "t90 [ms] ref / surr", "t90 err [%]", "overshoot [%] ref / surr",
             "overshoot err [pt]", "min p surr [bar] run / from step", "RMS diff [bar]",
             "within"]
_SCALE = {"rise_time": 1000.0, "t90": 1000.0, "overshoot": 1.0, "rms_error": 1.0}


def _f(value: Any, fmt: str = ".1f") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "**no**"
    return format(value, fmt)


def markdown_table(head: list[str], rows: list[list[str]]) -> str:
    """A GitHub markdown table."""
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def scenario_rows(doc: dict[str, Any], key: str = "scenarios") -> list[list[str]]:
    """One row per scenario (reference / surrogate; ✗ marks a missed target, and names the
    limits whose verdict differs between the plants); ``key="held"``: per held step."""
    rows = []
    for name, sc in doc.get(key, {}).items():
        cells = [name]
        for metric, scale in _SCALE.items():
            c = sc["fidelity"].get(metric)
            if c is None:
                cells.append("–")
                continue
            ref = None if c["reference"] is None else c["reference"] * scale
            sur = None if c["surrogate"] is None else c["surrogate"] * scale
            cells.append(f"{_f(ref)} / {_f(sur)}{'' if c['pass'] else ' ✗'}")
        low = sc["surrogate_min_pressure"]
        bad = low is None or low < ENVELOPE_TARGETS["min_pressure_bar"]
        cells.append(f"{_f(sc['reference_min_pressure'])} / {_f(low)}{' ✗' if bad else ''}")
        cells.append(_f(all(v["pass"] for v in sc["reference"]["limits"].values())))
        differ = [*sc["limits_failed_by_surrogate_only"],
                  *sc.get("limits_passed_by_surrogate_only", {})]
        sur_ok = all(v["pass"] for v in sc["surrogate"]["limits"].values())
        cells.append(_f(sur_ok) + (f" ✗ ({', '.join(differ)})" if differ else ""))
        cells.append(_f(bool(sc["passed"])))
        rows.append(cells)
    return rows


def cell_rows(doc: dict[str, Any]) -> list[list[str]]:
    """One row per grid cell."""
    rows = []
    for name, c in doc["grid"].items():
        r, s = c["reference"], c["surrogate"]
        t90 = [None if x is None else 1000.0 * x for x in (r.get("t90"), s.get("t90"))]
        within = "–" if c["within"] is None else _f(bool(c["within"]))
        rows.append([
            name, f"{_f(t90[0])} / {_f(t90[1])}", _f(c["t90_error_pct"]),
            f"{_f(r.get('overshoot'))} / {_f(s.get('overshoot'))}", _f(c["overshoot_error_pp"]),
            f"{_f(s.get('min_pressure'))} / {_f(s.get('min_pressure_after'))}",
            _f(c["rms_difference"], ".2f"), within,
        ])
    return rows


def target_lines(doc: dict[str, Any]) -> list[str]:
    """One line per envelope target with its value and verdict."""
    t = doc["targets"]
    frac = t["cells_within_fraction"]["value"]
    s = doc["summary"]
    floor = ""
    if s.get("surrogate_limited_runs"):
        held = len(s["surrogate_limited_runs"])
        floor = (f"; the model's output floor held it in {held} run{'' if held == 1 else 's'}, "
                 "so this target cannot see the model fall below that floor (see the last line)")
    return [
        f"scenarios meeting every target: {t['scenarios']['value']} of {t['scenarios']['target']}"
        f" (target: all) -- {'met' if t['scenarios']['pass'] else 'MISSED'}",
        f"grid step cells within t90 ±10 % and overshoot ±2 points: "
        f"{s['step_cells_within']} of {s['step_cells']}"
        + (f" ({100 * frac:.1f} %, target ≥ 95 %)" if frac is not None else "")
        + f" -- {'met' if t['cells_within_fraction']['pass'] else 'MISSED'}",
        *_missed_cells(doc),
        *_held_line(doc),
        f"lowest surrogate pressure in any run: {_f(s['surrogate_min_pressure'], '.2f')} bar "
        f"(target ≥ −1; reference {_f(s['reference_min_pressure'], '.2f')}{floor}) -- "
        f"{'met' if t['min_pressure']['pass'] else 'MISSED'}",
        _completed_line(doc),
    ] + _extrapolated_line(s) + _beyond_data_line(doc) + _limited_line(doc)


def _held_line(doc: dict[str, Any]) -> list[str]:
    """The held steps' target, when the grid had them."""
    t = doc["targets"].get("held")
    if t is None:
        return []
    bad = [name for name, s in doc["held"].items() if not s["passed"]]
    return [f"held steps (3 s at the top of the range) meeting every scenario target: "
            f"{t['value']} of {t['target']} (target: all) -- {'met' if t['pass'] else 'MISSED'}"
            + (f" ({', '.join(bad)})" if bad else "")]


def _completed_line(doc: dict[str, Any]) -> str:
    """Whether every run completed; if not, which did not and why the later ones were not run."""
    s = doc["summary"]
    runs = s.get("incomplete_runs") or []
    if not runs:
        return "runs completed: all"
    why = f"; {s['stopped']}" if s.get("stopped") else ""
    return f"runs completed: NOT all ({_runs_of(runs, s)} did not: {_first_runs(runs)}{why})"


def _missed_cells(doc: dict[str, Any]) -> list[str]:
    """The step cells outside the targets, each with what it misses by."""
    missed = []
    for cell in doc.get("grid", {}).values():
        if cell.get("type") == "ramp" or cell.get("within") is not False:
            continue
        text = {"t90": f"t90 {_f(cell.get('t90_error_pct'), '+.1f')} %",
                "overshoot": f"overshoot {_f(cell.get('overshoot_error_pp'), '+.1f')} points"}
        why = ([text[m] for m in cell_misses(cell)] if cell.get("completed", True)
               else ["run not completed"])
        missed.append(f"{cell['cell']} ({', '.join(why)})")
    return [f"cells outside: {', '.join(missed)} (surrogate minus reference)"] if missed else []


def _limited_line(doc: dict[str, Any]) -> list[str]:
    """Where an output limit of the surrogate's model held it (part of the model, counted)."""
    runs = doc["summary"].get("surrogate_limited_runs") or []
    if not runs:
        return []
    limits = ", ".join(
        " and ".join(f"{name} {op} {v:.3g}" for op, v in ((">=", b["lower"]), ("<=", b["upper"]))
                     if v is not None)
        for name, b in doc.get("surrogate_limits", {}).items())
    return [f"the surrogate's output limits ({limits}) held it in "
            f"{_runs_of(runs, doc['summary'])} runs: {_first_runs(runs)}"]


def _extrapolated_line(summary: dict[str, Any]) -> list[str]:
    """Where the surrogate left its training range (its verdict there is not backed by data)."""
    runs = summary.get("surrogate_extrapolated_runs") or []
    if not runs:
        return []
    return [f"the surrogate extrapolated (left its training range) in "
            f"{_runs_of(runs, summary)} runs: {_first_runs(runs)}; its verdict there is not "
            "backed by data"]


def _beyond_data_line(doc: dict[str, Any]) -> list[str]:
    """Where the demand went above the highest pressure of the surrogate's training data."""
    runs = doc["summary"].get("demand_beyond_data_runs") or []
    top = doc.get("surrogate_data_top_pressure")
    if not runs or top is None:
        return []
    return [f"the demand went above the highest pressure of the surrogate's training data "
            f"({top:.1f} bar) in {_runs_of(runs, doc['summary'])} runs: {_first_runs(runs)}; "
            "its verdict there is not backed by data"]


def _runs_of(runs: list[str], summary: dict[str, Any]) -> str:
    """``"N of M"``: how many of all the runs (scenarios, cells and held steps) ``runs`` are."""
    total = (summary["scenarios"] + summary["step_cells"] + summary["ramp_cells"]
             + summary.get("held", 0))
    return f"{len(runs)} of {total}"


def _first_runs(runs: list[str]) -> str:
    """The first four of ``runs`` and how many more."""
    return ", ".join(runs[:4]) + (f" and {len(runs) - 4} more" if len(runs) > 4 else "")


def remove_earlier_run(out_dir: str | Path) -> None:
    """Remove the files an earlier fidelity run wrote into ``out_dir``, if any.

    ``fidelity.json``, ``fidelity.md`` and the figures that ``fidelity.json`` lists (only those:
    other files in the folder are left alone).  Done before the runs, so that a run that breaks
    off leaves no verdict of another, and one with fewer scenarios or no grid leaves no heat map
    or overlay of the earlier one beside its own files.

    Raises
    ------
    DataError
        If one of them cannot be removed.
    """
    from .suite import remove_stale

    out = Path(out_dir)
    try:
        figures = json.loads((out / "fidelity.json").read_text(encoding="utf-8"))["figures"]
        names = [n for n in figures.values() if isinstance(n, str) and Path(n).name == n
                 and n.startswith(("fidelity_", "envelope_")) and n.endswith(".png")]
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        names = []
    remove_stale([out / n for n in names] + [out / "fidelity.md", out / "fidelity.json"])


def write_fidelity(run: FidelityRun, out_dir: str | Path) -> dict[str, str]:
    """Write every output file of a fidelity run into ``out_dir``; return name -> file name.

    ``fidelity.json`` comes last; if writing stops before it (an error, Ctrl-C, SIGTERM), the
    figures and ``fidelity.md`` written so far are removed again: no half of a report is left.
    """
    from .suite import remove_stale

    out = ensure_writable_dir(out_dir, argument="out_dir")
    written: list[Path] = []
    try:
        return _write_files(run, out, written)
    except BaseException:
        remove_stale(written, quiet=True)
        raise


def _write_files(run: FidelityRun, out: Path, written: list[Path]) -> dict[str, str]:
    """The body of :func:`write_fidelity`; appends each file to ``written`` once it is there."""
    from ..reporting.envelope_plots import plot_envelope_maps, plot_ramp_maps
    from ..reporting.plots import new_figure, plot_fidelity_overlay, write_figure

    doc = run.doc
    figures: dict[str, str] = {}
    failed: list[str] = []

    def overlay(name: str, r_ref: ClosedLoopResult, r_sur: ClosedLoopResult) -> Any:
        fig, axes = new_figure(1)
        plot_fidelity_overlay({"reference plant": r_ref, "surrogate": r_sur}, axes[0],
                              title=f"{name}: surrogate vs reference ({doc['controller']})")
        return fig

    draws: list[tuple[str, str, Callable[[], Any]]] = [
        (name, f"fidelity_{name}.png", functools.partial(overlay, name, *runs))
        for name, runs in run.scenario_runs.items()]
    for key, make in (("envelope_steps", plot_envelope_maps), ("envelope_ramps", plot_ramp_maps)):
        heat = make(doc)
        if heat is not None:
            draws.append((key, f"{key}.png", functools.partial(lambda fig: fig, heat)))
    for key, file, draw in draws:
        error = write_figure(draw, out / file)
        if error is None:
            written.append(out / file)
            figures[key] = file
        else:  # the tables and fidelity.json are still written
            failed.append(error)
    doc["figures"] = figures
    if failed:
        doc["figure_errors"] = failed
    md = [
        f"# Fidelity envelope: `{doc['surrogate']}` vs `{doc['reference']}`",
        "",
        f"Controller `{doc['controller']}`, measurement-noise seed {doc['seed']}"
        + (f"; every run at the controller's sample time {doc['sample_time']:g} s, not the "
           f"scenarios' {doc['scenario_sample_time']:g} s." if "scenario_sample_time" in doc
           else "."),
        "",
        *[f"* {line}" for line in target_lines(doc)],
        "",
        "## Scenarios (reference / surrogate)",
        "",
        markdown_table(SCENARIO_HEAD, scenario_rows(doc)),
        "",
    ]
    if doc.get("held"):
        md += ["## Held steps (reference / surrogate)", "",
               markdown_table(SCENARIO_HEAD, scenario_rows(doc, "held")), ""]
    if doc["grid"]:
        md += ["## Envelope grid", "", markdown_table(CELL_HEAD, cell_rows(doc)), ""]
        md += [f"![{k}]({v})" for k, v in figures.items() if k.startswith("envelope")] + [""]
    atomic_write_text(out / "fidelity.md", "\n".join(md))
    written.append(out / "fidelity.md")
    atomic_write_text(out / "fidelity.json", json.dumps(doc, indent=2) + "\n")
    return figures


def run_fidelity_job(
    plant: str | Path,
    out_dir: str | Path,
    *,
    reference: str | Path = "physics",
    controller: str = "nominal",
    controller_map: str | Mapping[str, str] | None = None,
    scenarios: list[str] | None = None,
    grid: str = "full",
    seed: int = 0,
    progress: Any = None,
    timeout: TimeLimit | None = None,
    done: Callable[[FidelityRun], int] | None = None,
) -> FidelityRun:
    """Run the fidelity envelope and write its files (see the module docstring).

    Parameters
    ----------
    plant : path-like
        Surrogate plant FMU.
    out_dir : path-like
        Output directory (created if needed).
    reference : path-like or ``"physics"``
        Reference plant.
    controller : str
        The controller under test: a name, ``CTRL.fmu``, ``CTRL.toml`` or ``module:function``
        (see :func:`~.fidelity.run_fidelity`).
    controller_map : str or mapping, optional
        ``ref=...,measured=...,command=...`` for a controller FMU.
    scenarios : list of str, optional
        Scenarios (default: every shipped one).
    grid : {"full", "coarse", "none"}
        Envelope grid.
    seed : int
        Measurement-noise seed.
    progress : callable, optional
        Called with each run's name.
    timeout : TimeLimit, optional
        Wall-clock limit of each run (none by default).  A run that exceeds it does not
        complete, the later runs are not run, the files are written and the process ends
        with the code ``done`` returns, else 1 (see :func:`~.fidelity.run_fidelity`).
    done : callable, optional
        Called with the :class:`FidelityRun` of a run that ran out of time, once its files
        are written, from the watchdog thread; returns the exit code.

    Returns
    -------
    FidelityRun
        The document written as ``fidelity.json`` (``doc``), the scenario runs, ``out_dir``;
        ``exit_code`` is 0 if every target is met, 1 otherwise.
    """
    from ..errors import DataError

    if grid not in GRIDS:
        raise DataError(f"grid: must be one of {', '.join(GRIDS)}, got {grid!r}", argument="grid")
    check_inputs(plant, reference, scenarios, GRIDS[grid], seed=seed)
    # created by write_fidelity: an FMU refused when it is opened (exit 2) leaves no folder
    check_writable_dir(out_dir, argument="out_dir")
    # once the plants are open: an FMU refused then is bad input, which keeps the earlier run

    def write(run: FidelityRun) -> FidelityRun:
        write_fidelity(run, out_dir)
        run.out_dir = Path(out_dir)
        return run

    def timed_out(run: FidelityRun) -> int:
        write(run)
        return done(run) if done is not None else run.exit_code

    return write(run_fidelity(
        plant, reference=reference, controller=controller, controller_map=controller_map,
        scenarios=scenarios,
        grid=GRIDS[grid], seed=seed, progress=progress, ready=lambda: remove_earlier_run(out_dir),
        timeout=timeout, timed_out=timed_out))
