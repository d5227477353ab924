"""``ebs-surrogate test``: many scenarios, one controller, one plant, in one process, for CI.

:func:`run_suite` checks every input first (every scenario, its baseline, its length and
sample time with the controller, the plant FMU at each sample time, the output paths; an error
there leaves every file as it was) and only then removes the ``summary.json`` and JUnit report
of an earlier run (a run that fails or breaks off leaves none claiming success) and runs the
scenarios one after the other with the plant FMU (and a controller FMU) instantiated once and
re-initialised between scenarios.  If an FMU answers ``fmi2Fatal``, FMI 2.0 allows no further
call of it: the remaining scenarios are not run and are reported as errors (``not run: ...``).
So after a scenario that ran out of its wall-clock limit (``timeout``, :mod:`.watchdog`): the
FMU is stuck in its call; the reports are written at once and the process ends.  It writes

* ``OUT/<scenario>/result.csv`` and ``metrics.json`` per scenario (as ``closed-loop`` does;
  ``response.png`` too with ``plot=True``);
* ``OUT/summary.json`` -- the verdict of every scenario with its failed limits and baseline
  metrics, and the totals;
* a JUnit XML report (:mod:`ebs_surrogate.closedloop.junit`) if asked for;
* with ``update_baseline``, each completed scenario's metrics as its baseline
  ``DIR/<scenario>.json`` (tolerances of a file replaced are kept), as ``closed-loop
  --update-baseline`` does for one.

Scenarios: the names or files given, plus every ``*.toml`` of a suite directory; all shipped
scenarios if neither is given.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import stat
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import DataError, ScenarioError
from ..fileio import (
    MAX_DOCUMENT_BYTES,
    atomic_write_text,
    check_writable_dir,
    ensure_writable_dir,
)
from .baselines import BaselineSpec, check_update, load_baseline, resolve_baseline
from .controller_io import open_controller
from .job import (
    RUN_FILES,
    at_sample_time,
    check_seed,
    run_scenario,
    skipped_run,
    update_baseline_file,
    write_run,
)
from .junit import write_junit
from .plant_io import open_plant
from .runresult import ClosedLoopRun, baseline_failures, limit_failures
from .scenario_model import Scenario
from .scenarios import known_scenarios, load_scenario
from .watchdog import Stuck, TimeLimit, opening, time_limit

__all__ = ["SuiteResult", "collect_scenarios", "run_suite", "remove_stale"]


@dataclass
class SuiteResult:
    """What :func:`run_suite` did.

    Attributes
    ----------
    runs : list of ClosedLoopRun
        One per scenario, in order.
    summary : dict
        The content of ``summary.json``.
    out_dir : Path
        Output directory.
    junit : Path or None
        The JUnit report, if written.
    times : list of float
        Wall time of each run (s).
    """

    runs: list[ClosedLoopRun]
    summary: dict[str, Any]
    out_dir: Path
    junit: Path | None = None
    times: list[float] = field(default_factory=list)

    @property
    def n_failed(self) -> int:
        """Scenarios that failed a limit or the baseline, or did not complete."""
        return sum(not r.passed for r in self.runs)

    @property
    def passed(self) -> bool:
        """Every scenario passed."""
        return self.n_failed == 0

    @property
    def exit_code(self) -> int:
        """0 if every scenario passed, else 1."""
        return 0 if self.passed else 1


def collect_scenarios(scenarios: Sequence[str] = (), suite_dir: str | Path | None = None
                      ) -> list[Scenario]:
    """Load the scenarios of a suite (see the module docstring).

    Raises
    ------
    ScenarioError
        A bad scenario, a suite directory that is missing or holds no ``*.toml``, or two
        scenarios of the same name (their output directories would collide).
    """
    loaded = [load_scenario(s) for s in scenarios]
    if suite_dir is not None:
        d = Path(suite_dir)
        if d.is_file():
            raise ScenarioError(f"suite_dir {d}: is a file, not a directory; give a scenario "
                                "file with --scenario", argument="suite_dir")
        if not d.is_dir():
            raise ScenarioError(f"suite_dir {d}: directory not found", argument="suite_dir")
        files = sorted(d.glob("*.toml"))
        if not files:
            raise ScenarioError(f"suite_dir {d}: no *.toml scenario files", argument="suite_dir")
        loaded += [load_scenario(f) for f in files]
    if not scenarios and suite_dir is None:
        loaded = [load_scenario(s) for s in known_scenarios()]
    seen: dict[str, Scenario] = {}
    for sc in loaded:
        first = seen.get(sc.name)
        if first is not None and _same_file(first.source, sc.source):
            raise ScenarioError(f"two scenarios are named `{sc.name}`: {sc.source} is given "
                                "twice; give each scenario once")
        if first is not None:
            raise ScenarioError(f"two scenarios are named `{sc.name}` "
                                f"({first.source} and {sc.source})")
        seen[sc.name] = sc
    return loaded


def _same_file(a: Path | None, b: Path | None) -> bool:
    return a is not None and b is not None and a.resolve() == b.resolve()


def _check_report_path(path: Path, out_dir: Path) -> None:
    """Refuse a JUnit path in a directory that neither exists nor is made with ``out_dir``."""
    if path.is_dir():
        raise DataError(f"junit {path}: is a directory", argument="junit")
    if path.absolute() == out_dir.absolute():
        raise DataError(f"junit {path}: is the output directory; name a file for the report",
                        argument="junit")
    parent = path.parent if str(path.parent) else Path(".")
    made = parent.absolute()
    out = out_dir.absolute()
    if made == out or out in made.parents:  # created with the output directory
        return
    if not parent.is_dir() or not os.access(parent, os.W_OK):
        raise DataError(f"junit {path}: directory {parent} does not exist or is not writable",
                       argument="junit")


def _refuse_foreign_report(path: Path) -> None:
    """Refuse a JUnit path that names an existing file other than a JUnit report -- an input
    such as the plant FMU, the controller or a scenario file, or the run's own
    ``summary.json``: writing (or, on an error, removing) it would destroy that file."""
    if not path.is_file():
        return
    try:
        with path.open("rb") as fh:
            head = fh.read(4096)
    except OSError as exc:
        raise DataError(f"junit {path}: cannot be read ({exc.strerror})",
                        argument="junit") from None
    if b"<testsuite" not in head:
        raise DataError(f"junit {path}: exists and is not a JUnit report; writing the report "
                        "would replace it, choose another name", argument="junit")


#: Keys every ``summary.json`` of this command holds (see :func:`_summary`): how an earlier
#: run's summary, which a run may replace or remove, is told from anybody else's file.
SUMMARY_KEYS = frozenset({"plant", "controller", "seed", "baseline", "n_scenarios", "n_passed",
                          "n_failed", "passed", "scenarios"})


def _refuse_foreign_summary(out: Path) -> None:
    """Refuse an ``OUT/summary.json`` that is not the summary of an earlier ``test`` run (the
    demo's ``summary.json``, a file of the user's, a folder): the run would replace it."""
    path = out / "summary.json"
    try:
        st = path.stat()
    except FileNotFoundError:
        return
    except OSError as exc:
        raise DataError(f"out_dir {out}: cannot read {path} ({exc.strerror or exc})",
                        argument="out_dir") from None
    doc: Any = None
    if stat.S_ISREG(st.st_mode) and st.st_size <= MAX_DOCUMENT_BYTES:
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise DataError(f"out_dir {out}: cannot read {path} ({exc.strerror or exc})",
                            argument="out_dir") from None
        except (UnicodeDecodeError, ValueError, RecursionError):
            doc = None
    if not (isinstance(doc, dict) and SUMMARY_KEYS <= doc.keys()
            and isinstance(doc["scenarios"], list)):
        what = "is a directory" if stat.S_ISDIR(st.st_mode) else "exists"
        raise DataError(f"out_dir {out}: {path} {what} and is not the summary of an earlier "
                        "`test` run; writing the summary would replace it, choose another "
                        "output directory", argument="out_dir")


def _scenario_folder(out: Path, sc: Scenario) -> Path:
    """``OUT/<scenario>``, refused where it would be another output or lie outside ``OUT``."""
    where = f" ({sc.source})" if sc.source is not None else ""
    folder = out / sc.name
    if sc.name in (".", ".."):
        raise ScenarioError(f"scenario `{sc.name}`{where}: its results folder would be {folder}, "
                            "not a folder of its own in the output directory; rename the file")
    if sc.name == "summary.json":
        raise ScenarioError(f"scenario `{sc.name}`{where}: its results folder would be the "
                            f"run's summary {folder}; rename the scenario file")
    if folder.exists() and not folder.is_dir():
        raise ScenarioError(f"scenario `{sc.name}`{where}: {folder} exists and is not a folder; "
                            "the run would write its results there")
    return folder


def _check_outputs(out: Path, scs: Sequence[Scenario], report: Path | None) -> None:
    """Refuse outputs of a run that are one another: a scenario whose results folder is the
    summary, a JUnit report that is the summary, a results folder or a file written in one
    (or lies inside such a file).  Checked before anything runs."""
    folders = [(_scenario_folder(out, sc), sc) for sc in scs]
    if report is None:
        return
    r = report.resolve()
    written = [(out / "summary.json", "the run's summary")]
    for folder, sc in folders:
        name = f"scenario `{sc.name}`" + (f" ({sc.source})" if sc.source is not None else "")
        if folder.resolve() == r:
            raise DataError(f"junit {report}: is the results folder of {name}; name another "
                            "file for the report", argument="junit")
        written += [(folder / f, f"written by {name}") for f in RUN_FILES]
    for path, what in written:
        p = path.resolve()
        if p == r or p in r.parents:
            inside = "is" if p == r else "lies inside"
            raise DataError(f"junit {report}: {inside} {path}, {what}; name another file for "
                            "the report", argument="junit")


def remove_stale(paths: Sequence[Path], *, quiet: bool = False) -> None:
    """Remove the reports of an earlier run, so that a failed run leaves none claiming success.

    Missing files and folders among ``paths`` are passed over.  A file that cannot be removed
    raises a :class:`~ebs_surrogate.errors.DataError` naming it, or with ``quiet`` is left.
    """
    for p in paths:
        try:
            p.unlink(missing_ok=True)
        except IsADirectoryError:
            pass
        except OSError as exc:
            if not quiet:
                raise DataError(f"cannot remove the old report {p}: {exc.strerror or exc}"
                                ) from None


def run_suite(
    plant: str,
    controller: str,
    out_dir: str | Path,
    *,
    scenarios: Sequence[str] = (),
    suite_dir: str | Path | None = None,
    baseline: BaselineSpec | None = None,
    update_baseline: bool = False,
    junit: str | Path | None = None,
    controller_map: str | Mapping[str, str] | None = None,
    plant_map: str | Mapping[str, str] | None = None,
    seed: int = 0,
    plot: bool = False,
    progress: Callable[[ClosedLoopRun], None] | None = None,
    timeout: TimeLimit | None = None,
    done: Callable[[SuiteResult], int] | None = None,
) -> SuiteResult:
    """Run a scenario suite (see the module docstring).

    Parameters
    ----------
    plant : str
        ``physics``, a plant FMU or a plant file.
    controller : str
        ``nominal``, ``detuned``, a controller FMU or file, or ``module:function``.
    out_dir : path-like
        Output directory.
    scenarios : sequence of str
        Scenario names or files.
    suite_dir : path-like, optional
        Directory whose ``*.toml`` files are added.
    baseline : True or path-like, optional
        ``True`` for the shipped baselines or a directory (``DIR/<scenario>.json``, else the
        shipped one); a single ``.json`` file only for a one-scenario suite.
    update_baseline : bool
        Write each completed scenario's metrics as its baseline in ``baseline`` (a directory,
        or a ``.json`` file for one scenario; not the shipped ones) instead of comparing; a
        scenario that does not complete leaves its file as it was and fails.
    junit : path-like, optional
        JUnit XML report to write; its directory must exist or lie in ``out_dir``.
    controller_map, plant_map : str or mapping, optional
        FMU variable names (``role=variable,...``).
    seed : int
        Measurement-noise seed (the same for every scenario).
    plot : bool
        Also write ``response.png`` per scenario (about as costly as the run itself).
    progress : callable, optional
        Called with each :class:`~ebs_surrogate.closedloop.runresult.ClosedLoopRun` as it finishes.
    timeout : TimeLimit, optional
        Wall-clock limit of each scenario's run (none by default).  A run that exceeds it
        fails (``timed out: ...``, naming the FMU and its call), the later scenarios are not
        run (the FMU is stuck in its call and cannot be called again), every report is
        written and the process ends (:func:`~.watchdog.time_limit`) with the code ``done``
        returns, else 1; with exit code 2 if the FMU was stuck in its first initialisation.
    done : callable, optional
        Called with the :class:`SuiteResult` of a suite that ran out of time, from the
        watchdog thread, before the process ends; returns the exit code.

    Raises
    ------
    EbsError
        Bad input, with a one-line message, before anything is run, written or removed (the
        ``summary.json`` and JUnit report of an earlier run are kept then).
    """
    # Every input first: an error here (exit 2) runs, writes and removes nothing, so the
    # reports of an earlier run stay as they were.
    seed = check_seed(seed)
    scs = collect_scenarios(scenarios, suite_dir)
    bases: list[tuple[dict[str, Any], str] | None] = []
    writes: dict[str, Path] = {}  # scenario -> the baseline its metrics replace
    if update_baseline and baseline is None:
        raise DataError("update_baseline needs a baseline directory or file",
                        argument="update_baseline")
    if isinstance(baseline, str | Path) and Path(baseline).suffix == ".json" and len(scs) > 1:
        raise DataError(f"baseline {baseline}: a suite of {len(scs)} scenarios needs a "
                        "baseline directory", argument="baseline")
    for sc in scs:
        if baseline is None or update_baseline:
            bases.append(None)
        if baseline is None:
            continue
        if update_baseline:
            writes[sc.name] = resolve_baseline(baseline, sc.name, for_writing=True)
            check_update(writes[sc.name], sc.name)
            continue
        path = resolve_baseline(baseline, sc.name)
        bases.append((load_baseline(path, sc.name), str(path)))
    out = check_writable_dir(out_dir, argument="out_dir")
    _refuse_foreign_summary(out)
    report = Path(junit) if junit is not None else None
    if report is not None:
        _refuse_foreign_report(report)
        _check_report_path(report, out)
    _check_outputs(out, scs, report)
    stale = [out / "summary.json", *([report] if report is not None else [])]
    started = False
    runs: list[ClosedLoopRun] = []
    times: list[float] = []

    def add(run: ClosedLoopRun, sc: Scenario, seconds: float) -> None:
        times.append(seconds)
        if sc.name in writes:
            update_baseline_file(run, sc, writes[sc.name], controller=controller, plant=plant,
                                 seed=seed)
        scenario_dir = ensure_writable_dir(out / sc.name, argument="out_dir")
        write_run(run, scenario_dir, plot=plot)
        runs.append(run)
        if progress is not None:
            progress(run)

    def finish() -> SuiteResult:
        done = ensure_writable_dir(out, argument="out_dir")
        summary = _summary(runs, plant=plant, controller=controller, seed=seed,
                           baseline=baseline)
        atomic_write_text(done / "summary.json", json.dumps(summary, indent=2) + "\n")
        if report is not None:
            report.parent.mkdir(parents=True, exist_ok=True)
            write_junit(report, [r.document for r in runs],
                        suite_name=f"{controller} on {plant}",
                        properties={"plant": plant, "controller": controller, "seed": seed,
                                    "baseline": summary["baseline"]},
                        times=times)
        return SuiteResult(runs, summary, done, report, times)

    def expired(i: int, t0: float, stuck: Stuck) -> int:
        """The scenario ``i`` ran out of time: it fails, the later ones are not run."""
        assert timeout is not None
        sc = scs[i]
        stuck.refuse_first(timeout, sc.duration)
        message = stuck.message(timeout, sc.duration)
        try:
            add(skipped_run(sc, ctrl, source, seed=seed, reason=f"timed out: {message}",
                            baseline_file=_file(bases[i]), samples=stuck.samples), sc,
                time.perf_counter() - t0)
            hung = stuck.who or "the run"
            why = (f"not run: {hung} stopped answering in scenario `{sc.name}` and cannot be "
                   "called again (run these scenarios alone with --scenario)")
            for later, base in zip(scs[i + 1:], bases[i + 1:], strict=True):
                add(skipped_run(later, ctrl, source, seed=seed, reason=why,
                                baseline_file=_file(base)), later, 0.0)
            res = finish()
        except BaseException:
            remove_stale(stale, quiet=True)
            raise
        return done(res) if done is not None else res.exit_code

    try:
        with contextlib.ExitStack() as stack:
            with opening(timeout):
                # the plant first: see the notes of open_plant
                source = stack.enter_context(open_plant(plant, plant_map=plant_map,
                                                        check_sample_time=None))
                ctrl = stack.enter_context(open_controller(controller,
                                                           controller_map=controller_map))
                # every scenario at its controller's sample time, and the plant at each:
                # checked before the first run, so that bad input runs nothing, writes nothing
                for sc in scs:
                    dt = ctrl.controller(sc.sample_time).sample_time
                    at_sample_time(sc, dt).check_length()
                    source.plant(dt)
            # Every input is checked and the run starts: from here a run that fails or breaks
            # off leaves no report (of an earlier run, or half of this one's) claiming success.
            started = True
            remove_stale(stale)
            stopped: str | None = None
            for i, (sc, base) in enumerate(zip(scs, bases, strict=True)):
                t0 = time.perf_counter()
                if stopped is None:
                    limit = None if timeout is None else timeout.seconds(sc.duration)
                    with time_limit(limit, functools.partial(expired, i, t0)):
                        run = run_scenario(sc, ctrl, source, seed=seed,
                                           baseline=None if base is None else base[0],
                                           baseline_file=_file(base))
                else:
                    run = skipped_run(sc, ctrl, source, seed=seed, reason=stopped,
                                      baseline_file=_file(base))
                add(run, sc, time.perf_counter() - t0)
                if stopped is None and (source.fatal or ctrl.fatal):
                    what = "plant" if source.fatal else "controller"
                    stopped = (f"not run: the {what} FMU returned fmi2Fatal in scenario "
                               f"`{sc.name}`, after which FMI 2.0 allows no call of it")
        res = finish()
    except BaseException:
        if started:  # e.g. the JUnit report could not be written: no summary alone either
            remove_stale(stale, quiet=True)
        raise
    return res


def _file(base: tuple[dict[str, Any], str] | None) -> str | None:
    """The baseline file of a scenario, if it has one."""
    return None if base is None else base[1]


def _summary(runs: Sequence[ClosedLoopRun], *, plant: str, controller: str, seed: int,
             baseline: BaselineSpec | None) -> dict[str, Any]:
    rows = []
    for r in runs:
        doc = r.document
        base = doc.get("baseline")
        rows.append({
            "scenario": r.scenario,
            "passed": r.passed,
            "completed": doc["completed"],
            "limits_passed": all(v["pass"] for v in doc["limits"].values()) and doc["completed"],
            "baseline_passed": base.get("passed") if isinstance(base, dict) else None,
            "baseline_file": base.get("file") if isinstance(base, dict) else None,
            "baseline_updated": base.get("updated") if isinstance(base, dict) else None,
            "failed_limits": limit_failures(doc),
            "failed_baseline": baseline_failures(doc),
            "results": r.scenario,
        })
    n_failed = sum(not row["passed"] for row in rows)
    return {
        "plant": plant,
        "controller": controller,
        "seed": seed,
        "baseline": ("shipped" if baseline is True else
                     None if baseline is None else str(baseline)),
        "n_scenarios": len(rows),
        "n_passed": len(rows) - n_failed,
        "n_failed": n_failed,
        "passed": n_failed == 0,
        "scenarios": rows,
    }
