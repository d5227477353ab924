"""The whole mission in one command: data, models, FMUs, closed loop and the report."""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import sys
import tempfile
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import ConvergenceWarning, DataError
from ..fileio import check_writable_dir, current_umask

if TYPE_CHECKING:
    from ..data import Dataset
    from ..runtime.narx import NarxModel

__all__ = ["run_demo", "DemoRun", "DEMO_STEPS", "FMU_TOLERANCE", "fmu_matches"]

#: The demo's steps, in order (the progress bar counts them).
DEMO_STEPS = (
    "generate data",
    "paper study (n = 2, 3, 4, 5)",
    "actuator model",
    "export and check FMUs",
    "closed loop: scenarios and envelope grid",
    "report",
)


#: What a demo writes into its folder, and the keys of its ``summary.json``.
DEMO_ENTRIES = frozenset({"closed_loop", "data", "figures", "fmus", "models", "report.md",
                          "summary.json"})
_SUMMARY_KEYS = ("actuator", "checks_passed", "closed_loop", "paper", "fmus")


#: The largest difference between an FMU and the Python free run over a validation record,
#: relative to the output's peak, that the demo's FMU check passes.  The pythonfmu FMUs run the
#: package's own runtime (bit for bit with fed-back outputs, about 1e-13 for the static paper
#: map); the native FMU does the same arithmetic in C, in another order, and its rounding grows
#: over a free run (1.1e-12 on val2 of seed 2).  A wrong model constant differs by 1e-6 or more.
FMU_TOLERANCE = {"pythonfmu": 1e-12, "native": 1e-10}


def fmu_matches(key: str, identity: dict[str, dict[str, Any]]) -> bool:
    """Whether the FMU ``key`` of the demo (``actuator_native``: the native runtime) matched the
    Python free run on every record of ``identity`` (:func:`~..fmu.check.compare_with_model`'s
    results) within :data:`FMU_TOLERANCE`."""
    tol = FMU_TOLERANCE["native" if key.endswith("_native") else "pythonfmu"]
    return all(v["max_rel_diff"] <= tol for v in identity.values())


def _is_demo_dir(folder: Path) -> bool:
    """Whether ``folder`` holds an earlier demo's output and nothing else.

    Every entry must be one a demo writes (:data:`DEMO_ENTRIES`), with a ``report.md`` and a
    ``summary.json`` that has the demo's keys.  Other commands write a ``summary.json`` too
    (``test``, ``fidelity``), so that file alone is not enough.
    """
    import json  # noqa: PLC0415

    try:
        names = {p.name for p in folder.iterdir()}
        if not names <= DEMO_ENTRIES or not (folder / "report.md").is_file():
            return False
        doc = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(doc, dict) and all(key in doc for key in _SUMMARY_KEYS)


@contextlib.contextmanager
def _staging(out: Path) -> Iterator[Path]:
    """A fresh folder beside ``out`` that replaces ``out`` only when the block succeeds.

    ``out`` is checked before the block: it must not be a file, the current folder or one
    above it, or a folder holding anything but an earlier demo's output (:func:`_is_demo_dir`),
    since the whole folder is replaced.
    """
    if out.exists() and not out.is_dir():  # checked before the work too, not only after it
        raise DataError(f"out_dir {out}: exists and is not a directory", argument="out_dir")
    check_writable_dir(out, argument="out_dir")  # a file on the way: "(File exists)" said mkdir
    here = Path.cwd().resolve()
    if out.resolve() == here or out.resolve() in here.parents:
        raise DataError(f"out_dir {out}: is the current folder or one above it; the demo "
                        "replaces its whole folder, so name a new one", argument="out_dir")
    if out.is_dir() and any(out.iterdir()) and not _is_demo_dir(out):
        raise DataError(f"out_dir {out}: holds files that are not an earlier demo's output; "
                        "the demo replaces its whole folder, so name a new or empty one",
                        argument="out_dir")
    parent = out.resolve().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        if not parent.is_dir():
            raise NotADirectoryError(20, "not a directory")
        stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".new", dir=parent))
        os.chmod(stage, 0o777 & ~current_umask())  # a folder like any other, not mkdtemp's 0700
    except OSError as exc:
        raise DataError(f"out_dir {out}: cannot write there ({exc.strerror or exc})",
                        argument="out_dir") from None
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    if out.exists() and not out.is_dir():
        shutil.rmtree(stage, ignore_errors=True)
        raise DataError(f"out_dir {out}: exists and is not a directory", argument="out_dir")
    old = None
    if out.exists():
        old = parent / f".{out.name}.old-{os.getpid()}"
        os.replace(out, old)
    os.replace(stage, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@dataclass(frozen=True)
class DemoRun:
    """A finished demo.

    Attributes
    ----------
    out_dir : Path
        The folder with ``report.md`` and ``summary.json``.
    summary : dict
        Every number of the report (the content of ``summary.json``).
    """

    out_dir: Path
    summary: dict[str, Any]

    @property
    def report(self) -> Path:
        """``report.md``."""
        return self.out_dir / "report.md"

    @property
    def exit_code(self) -> int:
        """0 if the FMUs passed their checks (validation, FMU vs Python identity), else 1."""
        return 0 if self.summary["fmu_checks_passed"] else 1


def run_demo(
    out_dir: str | Path = "ebs-demo", *, seed: int = 0, progress: bool = True,
    worker: bool = False,
) -> DemoRun:
    """Run every stage on the reference brake module and write ``out_dir/report.md``.

    Steps: generate the training and three validation sets; train the paper model (n = 2 ... 5)
    and the actuator model (with ``worker``, side by side in two processes); export both as
    FMUs and check them (fmpy validation, FMU vs Python identity); run every closed-loop
    scenario with the surrogate FMU and the physics plant FMU; write ``report.md`` (figures and
    tables) and ``summary.json`` (every number in the report).
    Re-running into the same folder replaces it (the new run is built beside it first).

    Parameters
    ----------
    out_dir : str or Path
        The output folder.
    seed : int
        Seed of the generated data.
    progress : bool
        Show a progress bar on stderr.
    worker : bool
        Run the paper study in a second process (:class:`~.worker.Beside`) while this one
        trains the actuator model (``ebs-surrogate demo`` does; about 40 s shorter on two
        cores, the same files).  A
        script that asks for it must keep its work under ``if __name__ == "__main__":``, as
        for any :mod:`multiprocessing` ``spawn`` worker; without it the study runs here.

    Returns
    -------
    DemoRun
        The folder and the summary; its ``exit_code`` is 1 if an FMU check failed (validation,
        FMU vs Python identity), else 0.  Closed-loop fidelity targets are study results: met
        or missed, they are reported in ``report.md``, not turned into an exit code.
    """
    from tqdm import tqdm

    from ..plant.generate import check_seed
    from . import report as report_mod

    seed = check_seed(seed)
    if isinstance(out_dir, str) and not out_dir.strip():
        raise DataError("out_dir: empty folder name", argument="out_dir")
    out = Path(out_dir)
    times: dict[str, float] = {}
    start = time.perf_counter()
    with _staging(out) as root:
        bar = tqdm(total=len(DEMO_STEPS), desc="demo", unit="step", file=sys.stderr,
                   disable=not progress, dynamic_ncols=True)

        def stage(name: str) -> None:
            bar.set_description(name)

        def done(name: str, t0: float, seconds: float | None = None) -> None:
            times[name] = time.perf_counter() - t0 if seconds is None else seconds
            bar.write(f"  {name}: {times[name]:.1f} s")
            bar.update(1)

        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", ConvergenceWarning)
                summary = _run(root, seed, stage, done, worker)
            notes = sorted({str(w.message) for w in caught
                            if issubclass(w.category, ConvergenceWarning)})
            for note in notes:
                bar.write(f"  note: {note}")
            summary["notes"] = notes
            t0 = time.perf_counter()
            stage(DEMO_STEPS[-1])
            # With `worker` steps 2 and 3 overlap: the total is the wall time, not their sum.
            summary["timing_s"] = {**times, "total_before_report": time.perf_counter() - start}
            report_mod.write_report(root, summary)
            done(DEMO_STEPS[-1], t0)
        finally:
            bar.close()
    return DemoRun(out, summary)


def _run(root: Path, seed: int, stage: Any, done: Any, worker: bool) -> dict[str, Any]:
    from ..closedloop.fidelity import FULL_GRID, run_fidelity
    from ..closedloop.fidelity_job import write_fidelity
    from ..closedloop.scenarios import known_scenarios
    from ..data import read_csv, write_csv, write_manifest
    from ..fmu.check import compare_with_model, validate
    from ..fmu.export import export_model_fmu, export_physics_fmu
    from ..identification.modelfile import load_model
    from ..plant import generate_default, generate_ident, generate_steps
    from .envelope_plots import coverage_stats, plot_coverage
    from .plots import save_figure as save_png
    from .worker import Beside

    summary: dict[str, Any] = {"seed": seed}
    figs = root / "figures"
    models_dir = root / "models"
    fmus = root / "fmus"
    for d in (figs, models_dir, fmus, root / "data"):
        d.mkdir(parents=True, exist_ok=True)

    # 1. data
    t0 = time.perf_counter()
    stage(DEMO_STEPS[0])
    generated = {**generate_default(seed=seed), "steps": generate_steps(seed=seed)}
    for key, ds in generated.items():
        write_csv(ds, root / "data" / f"{key}.csv")
    # Everything below works on the files as written (read back as `train` reads them), so
    # that `ebs-surrogate train` on `data/` reproduces the demo's model files byte for byte.
    written = {key: read_csv(root / "data" / f"{key}.csv") for key in generated}
    sets = {key: ds for key, ds in written.items() if key != "steps"}
    steps = written["steps"]
    summary["data"] = {
        key: {
            "file": f"data/{key}.csv",
            "duration_s": ds.duration,
            "n_samples": ds.n_samples,
            "sample_time_s": ds.sample_time,
            "max_pressure_bar": float(ds["actuator_pressure"].max()),
            # steps.csv is driven by a pressure demand: no pedal
            "max_pedal_travel_mm": (float(ds["pedal_travel"].max())
                                    if "pedal_travel" in ds.signals else None),
            "max_volume_cm3": float(ds["actuator_volume"].max()),
        }
        for key, ds in written.items()
    }
    ident = generate_ident(seed=seed, only=("train",))["train"]
    write_csv(ident, root / "data" / "ident_train.csv")
    write_manifest(root / "data", {**written, "ident_train": ident}, extra={"seed": seed})
    covered = {"train (default)": sets["train"], "steps (default)": steps,
               "ident_train (--experiment ident)": ident}
    save_png(plot_coverage(covered), figs / "coverage.png")
    summary["coverage"] = {
        "figure": "figures/coverage.png",
        "sets": {k: {"duration_s": ds.duration, **coverage_stats(ds)} for k, ds in covered.items()},
    }
    done(DEMO_STEPS[0], t0)
    train = sets["train"]
    val = {k: v for k, v in sets.items() if k != "train"}

    # 2. and 3. With `worker`, the paper study runs in a second process while this one trains
    # the actuator model: the two are independent, and each keeps about one core busy.
    t0 = time.perf_counter()
    stage(f"{DEMO_STEPS[1]} and {DEMO_STEPS[2]}")
    with Beside(_paper_step, train, val, root, enabled=worker) as paper_step:
        act, act_path, summary["actuator"] = _actuator_step(root, train, steps, val)
        act_seconds = time.perf_counter() - t0
        summary["paper"], paper_notes, paper_seconds = paper_step.result()
    for note in paper_notes:  # raised in the worker: hand them to the run's notes
        warnings.warn(note, ConvergenceWarning, stacklevel=1)
    done(DEMO_STEPS[1], t0, paper_seconds)
    done(DEMO_STEPS[2], t0, act_seconds)

    # 4. FMUs
    t0 = time.perf_counter()
    stage(DEMO_STEPS[3])
    paper_path = models_dir / "paper_n4.json"
    fmu_files = {
        "paper_n4": export_model_fmu(paper_path, fmus / "paper_n4.fmu", validate=False),
        "actuator": export_model_fmu(act_path, fmus / "actuator.fmu", validate=False),
        # The same model as plain C (linux64/win64/darwin64 with ziglang, else the host only).
        "actuator_native": export_model_fmu(act_path, fmus / "actuator_native.fmu",
                                            runtime="native", validate=False),
        "physics": export_physics_fmu(fmus / "physics.fmu", validate=False),
    }
    fmu_summary: dict[str, Any] = {}
    checked: dict[str, NarxModel] = {"paper_n4": load_model(paper_path), "actuator": act,
                                     "actuator_native": act}
    for key, path in fmu_files.items():
        problems = validate(path)
        entry: dict[str, Any] = {
            "file": f"fmus/{path.name}",
            "size_bytes": path.stat().st_size,
            "validate_fmu": problems,
            "valid": not problems,
        }
        found = checked.get(key)
        if found is not None:
            entry["identity"] = {name: compare_with_model(path, found, ds)
                                 for name, ds in val.items()}
            entry["identical"] = fmu_matches(key, entry["identity"])
        fmu_summary[key] = entry
    summary["fmus"] = fmu_summary
    done(DEMO_STEPS[3], t0)

    # 5. closed loop
    t0 = time.perf_counter()
    stage(DEMO_STEPS[4])
    fid_run = run_fidelity(fmu_files["actuator"], reference=fmu_files["physics"],
                           scenarios=known_scenarios(), grid=FULL_GRID, seed=seed)
    fid = fid_run.doc
    # The run saw the FMUs in the unfinished output folder; name them as the report does.
    fid["surrogate"], fid["reference"] = "fmus/actuator.fmu", "fmus/physics.fmu"
    figures = write_fidelity(fid_run, root / "closed_loop")
    fid["figures"] = {name: f"closed_loop/{f}" for name, f in figures.items()}
    fid["grid_name"] = "full"
    summary["closed_loop"] = fid
    done(DEMO_STEPS[4], t0)

    fmu_ok = all(e["valid"] and e.get("identical", True) for e in fmu_summary.values())
    # A model whose free run diverges, is worse than its ARX, kept its untrained start or fails
    # the closed-loop check fails the run, whatever the closed loop measured.
    summary["checks_passed"] = bool(fmu_ok and fid["passed"] and not summary["actuator"]["faults"])
    summary["fmu_checks_passed"] = bool(fmu_ok)
    return summary


def _actuator_step(
    root: Path, train: Dataset, steps: Dataset, val: dict[str, Dataset]
) -> tuple[NarxModel, Path, dict[str, Any]]:
    """Step 3: train the actuator preset (with its closed-loop check), score and plot it."""
    from ..closedloop.checked_fit import train_checked
    from ..identification.evaluation import (
        arx_baseline_fit,
        evaluate_model,
        model_verdicts,
        strict_verdicts,
    )
    from ..identification.freerun import free_run
    from ..identification.identify import TrainingSettings
    from ..identification.modelfile import save_model
    from ..identification.regressors import PRESETS
    from .paper_plots import plot_model_vs_data, save_figure

    t0 = time.perf_counter()
    figs = root / "figures"
    preset = PRESETS["actuator"]
    kept = train_checked([train, steps], preset.structure([train, steps]),
                         TrainingSettings(n_mfs=preset.n_mfs, floors=preset.floors),
                         preset.checked_terms, name="actuator", description=preset.description)
    act, act_fit, check = kept.model, kept.result, kept.check
    act_path = save_model(act, root / "models" / "actuator.json")
    act_summary: dict[str, Any] = {
        "model": "models/actuator.json",
        "terms": act.structure.term_names(),
        "n_mfs": list(kept.n_mfs),
        "dropped_terms": {"terms": list(kept.dropped), "because": kept.because},
        "retained_terms": {"terms": list(kept.retained), "because": kept.because,
                           "without_them": kept.without},
        "n_rules": act.params.n_rules,
        "n_iter": act_fit.n_iter,
        "best_iter": act_fit.best_iter,
        "focus": act_fit.focus,
        "shrinkage": act_fit.ridge,
        "sim_n_iter": max(0, len(act_fit.sim_cost_history) - 1),
        "sim_message": act_fit.sim_message,
        "fit": {},
        "arx_fit": {},
        "guarded_samples": {},
        "diverged": {},
        "limited_samples": {},
        "output_limits": {
            name: {"lower": lo if math.isfinite(lo) else None,
                   "upper": hi if math.isfinite(hi) else None}
            for name, (lo, hi) in act.limits_by_output().items()},
        "excursions": {},
        # What training found about the model itself (it kept its untrained start or the ARX,
        # the closed-loop check's findings), then each record's verdicts.
        "verdicts": model_verdicts(act.metrics or {}),
        "figures": {},
    }
    for name, ds in {"train": train, "steps": steps, **val}.items():
        rep = evaluate_model(act, ds)
        act_summary["fit"][name] = rep["outputs"]
        act_summary["fit"][name]["extrapolating_fraction"] = rep["extrapolating_fraction"]
        # the ARX fit the verdicts compare with: the better of its guarded and plain free run
        act_summary["arx_fit"][name] = {k: arx_baseline_fit(rep["arx"], k)
                                        for k in (rep["arx"] or {}).get("outputs", {})}
        act_summary["guarded_samples"][name] = rep["guarded_samples"]
        act_summary["diverged"][name] = bool(rep["diverged"])
        act_summary["limited_samples"][name] = rep["limited_samples"]
        if rep["excursions"] and name not in ("train", "steps"):
            act_summary["excursions"][name] = rep["excursions"]
        act_summary["verdicts"] += rep["verdicts"]
        if name not in ("train", "steps"):
            Y, _ = free_run(act, ds)
            fig = plot_model_vs_data(ds, act.structure.outputs, {"CANFIS actuator": Y},
                                     title=f"Actuator model, {name} (free run)")
            key = f"actuator_{name}"
            save_figure(fig, figs / f"{key}.png")
            act_summary["figures"][key] = f"figures/{key}.png"
    act_summary["faults"] = strict_verdicts(act_summary["verdicts"])
    act_summary["closed_loop_lowest_pressure"] = check.get("lowest_pressure")
    act_summary["closed_loop_limited_runs"] = len(check.get("limited_runs", []))
    act_summary["closed_loop_runs"] = check.get("runs")
    act_summary["train_seconds"] = time.perf_counter() - t0
    return act, act_path, act_summary


def _paper_step(
    train: Dataset, val: dict[str, Dataset], root: Path
) -> tuple[dict[str, Any], list[str], float]:
    """Step 2: the paper study, its model files and figures (run in a worker process).

    Returns the report's ``paper`` section, the convergence warnings the study raised (the
    worker's warnings do not reach the caller's filters) and the step's wall time.
    """
    from ..identification.modelfile import save_model
    from .paper_plots import write_paper_figures
    from .paper_study import run_paper_study

    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        study = run_paper_study(train, val)
        for n, model in study.models.items():
            save_model(model, root / "models" / f"paper_n{n}.json")
        paper_figs = write_paper_figures(study, root / "figures")
    notes = [str(w.message) for w in caught if issubclass(w.category, ConvergenceWarning)]
    for w in caught:  # anything else is shown as it would be in-process
        if not issubclass(w.category, ConvergenceWarning):
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    section = {
        **study.summary(),
        "figures": {k: str(p.relative_to(root)) for k, p in paper_figs.items()},
        "models": {str(n): f"models/paper_n{n}.json" for n in study.models},
    }
    return section, notes, time.perf_counter() - t0
