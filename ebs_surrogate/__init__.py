"""ebs-surrogate: CANFIS neuro-fuzzy surrogate models of electrohydraulic brake modules.

The workflow a script needs, in order (``data/`` from ``ebs-surrogate generate --out data``)::

    import ebs_surrogate as ebs

    train = ebs.read_csv("data/train.csv")
    preset = ebs.PRESETS["paper"]
    settings = ebs.TrainingSettings(n_mfs=preset.n_mfs)
    model, fit = ebs.train_model([train], preset.structure([train]), settings, name="paper")
    ebs.save_model(model, "paper.json")
    report = ebs.evaluate_model(model, ebs.read_csv("data/val1.csv"))
    ebs.export_model_fmu("paper.json", "paper.fmu")
    # The closed loop needs a plant: the actuator preset (plunger command in).
    records = [train, ebs.read_csv("data/steps.csv")]
    act = ebs.PRESETS["actuator"]
    kept = ebs.train_checked(records, act.structure(records),
                             ebs.TrainingSettings(n_mfs=act.n_mfs, floors=act.floors),
                             act.checked_terms, name="actuator")  # as `train --preset` does
    ebs.save_model(kept.model, "actuator.json")
    ebs.export_model_fmu("actuator.json", "actuator.fmu")
    run = ebs.run_closed_loop_job("actuator.fmu", "step_100bar", "results")
    fidelity = ebs.run_fidelity_job("actuator.fmu", "fidelity", grid="coarse")

Names load on first use, so ``import ebs_surrogate`` stays cheap (scikit-learn, fmpy,
python-control and matplotlib are imported only by the parts that need them).  The
sub-packages hold the rest: :mod:`ebs_surrogate.data`, :mod:`ebs_surrogate.fmu`,
:mod:`ebs_surrogate.closedloop`, :mod:`ebs_surrogate.plant`, :mod:`ebs_surrogate.reporting`.
"""

from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

from .errors import (
    ConvergenceWarning,
    DataError,
    EbsError,
    ExtrapolationWarning,
    FmuError,
    ModelFileError,
    ScenarioError,
)
from .signals import SIGNALS, Signal
from .units import SAMPLE_TIME

if TYPE_CHECKING:
    from sklearn.exceptions import NotFittedError

    from .closedloop.checked_fit import CheckedFit, train_checked
    from .closedloop.control_design import design_pi
    from .closedloop.controllers import (
        BoostController,
        detuned_controller,
        make_controller,
        nominal_controller,
    )
    from .closedloop.fidelity import FidelityRun, run_fidelity
    from .closedloop.fidelity_job import run_fidelity_job
    from .closedloop.harness import ClosedLoopResult, run_closed_loop
    from .closedloop.job import run_closed_loop_job
    from .closedloop.runresult import ClosedLoopRun
    from .closedloop.scenario_model import Scenario
    from .closedloop.scenarios import known_scenarios, load_scenario
    from .closedloop.suite import SuiteResult, run_suite
    from .data import (
        Dataset,
        read_csv,
        read_dataset,
        read_mdf,
        resample,
        split,
        write_csv,
        write_manifest,
        write_mdf,
    )
    from .fmu.export import export_model_fmu, export_physics_fmu
    from .identification.estimator import CanfisRegressor
    from .identification.evaluation import evaluate_model
    from .identification.freerun import free_run
    from .identification.identify import TrainingSettings, train_model
    from .identification.mfs_default import resolve_mfs
    from .identification.mfs_search import select_mfs
    from .identification.modelfile import load_model, save_model
    from .identification.regressors import PRESETS, Preset
    from .identification.training import FitResult
    from .plant import generate_default, generate_ident, generate_steps
    from .reporting.demo import DemoRun, run_demo
    from .runtime.narx import NarxModel, NarxStructure, Term

try:
    __version__ = version("ebs-surrogate")
except PackageNotFoundError:  # pragma: no cover - running from a source tree never installed
    __version__ = "0+unknown"

#: Public name -> module that defines it (imported on first access).
_LAZY: dict[str, str] = {
    # data
    "Dataset": "ebs_surrogate.data",
    "read_csv": "ebs_surrogate.data",
    "read_mdf": "ebs_surrogate.data",
    "read_dataset": "ebs_surrogate.data",
    "write_csv": "ebs_surrogate.data",
    "write_mdf": "ebs_surrogate.data",
    "write_manifest": "ebs_surrogate.data",
    "resample": "ebs_surrogate.data",
    "split": "ebs_surrogate.data",
    # identification
    "TrainingSettings": "ebs_surrogate.identification.identify",
    "train_model": "ebs_surrogate.identification.identify",
    "evaluate_model": "ebs_surrogate.identification.evaluation",
    "select_mfs": "ebs_surrogate.identification.mfs_search",
    "PRESETS": "ebs_surrogate.identification.regressors",
    "resolve_mfs": "ebs_surrogate.identification.mfs_default",
    "Preset": "ebs_surrogate.identification.regressors",
    "free_run": "ebs_surrogate.identification.freerun",
    "FitResult": "ebs_surrogate.identification.training",
    "NarxModel": "ebs_surrogate.runtime.narx",
    "NarxStructure": "ebs_surrogate.runtime.narx",
    "Term": "ebs_surrogate.runtime.narx",
    "load_model": "ebs_surrogate.identification.modelfile",
    "save_model": "ebs_surrogate.identification.modelfile",
    "CanfisRegressor": "ebs_surrogate.identification.estimator",
    "NotFittedError": "sklearn.exceptions",
    # FMU
    "export_model_fmu": "ebs_surrogate.fmu.export",
    "export_physics_fmu": "ebs_surrogate.fmu.export",
    # closed loop
    "train_checked": "ebs_surrogate.closedloop.checked_fit",
    "CheckedFit": "ebs_surrogate.closedloop.checked_fit",
    "BoostController": "ebs_surrogate.closedloop.controllers",
    "design_pi": "ebs_surrogate.closedloop.control_design",
    "make_controller": "ebs_surrogate.closedloop.controllers",
    "nominal_controller": "ebs_surrogate.closedloop.controllers",
    "detuned_controller": "ebs_surrogate.closedloop.controllers",
    "Scenario": "ebs_surrogate.closedloop.scenario_model",
    "load_scenario": "ebs_surrogate.closedloop.scenarios",
    "known_scenarios": "ebs_surrogate.closedloop.scenarios",
    "run_closed_loop": "ebs_surrogate.closedloop.harness",
    "ClosedLoopResult": "ebs_surrogate.closedloop.harness",
    "run_closed_loop_job": "ebs_surrogate.closedloop.job",
    "ClosedLoopRun": "ebs_surrogate.closedloop.runresult",
    "run_suite": "ebs_surrogate.closedloop.suite",
    "SuiteResult": "ebs_surrogate.closedloop.suite",
    "run_fidelity": "ebs_surrogate.closedloop.fidelity",
    "FidelityRun": "ebs_surrogate.closedloop.fidelity",
    "run_fidelity_job": "ebs_surrogate.closedloop.fidelity_job",
    # generate and demo
    "generate_default": "ebs_surrogate.plant",
    "generate_steps": "ebs_surrogate.plant",
    "generate_ident": "ebs_surrogate.plant",
    "run_demo": "ebs_surrogate.reporting.demo",
    "DemoRun": "ebs_surrogate.reporting.demo",
}


def __getattr__(name: str) -> Any:
    """Import a public name of :data:`__all__` from its module on first access."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module `ebs_surrogate` has no attribute `{name}`")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """Module attributes including the lazily loaded public names."""
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "__version__",
    "SAMPLE_TIME",
    "SIGNALS",
    "Signal",
    "EbsError",
    "DataError",
    "ModelFileError",
    "ScenarioError",
    "FmuError",
    "ConvergenceWarning",
    "ExtrapolationWarning",
    "Dataset",
    "read_csv",
    "read_mdf",
    "read_dataset",
    "write_csv",
    "write_mdf",
    "write_manifest",
    "resample",
    "split",
    "TrainingSettings",
    "train_model",
    "evaluate_model",
    "select_mfs",
    "PRESETS",
    "resolve_mfs",
    "Preset",
    "free_run",
    "FitResult",
    "NarxModel",
    "NarxStructure",
    "Term",
    "load_model",
    "save_model",
    "CanfisRegressor",
    "NotFittedError",
    "export_model_fmu",
    "export_physics_fmu",
    "train_checked",
    "CheckedFit",
    "BoostController",
    "design_pi",
    "make_controller",
    "nominal_controller",
    "detuned_controller",
    "Scenario",
    "load_scenario",
    "known_scenarios",
    "run_closed_loop",
    "ClosedLoopResult",
    "run_closed_loop_job",
    "ClosedLoopRun",
    "run_suite",
    "SuiteResult",
    "run_fidelity",
    "FidelityRun",
    "run_fidelity_job",
    "generate_default",
    "generate_steps",
    "generate_ident",
    "run_demo",
    "DemoRun",
]
