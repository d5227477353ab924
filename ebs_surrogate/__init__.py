"""ebs-surrogate: CANFIS neuro-fuzzy surrogate models of electrohydraulic brake modules."""

from __future__ import annotations

from .canfis import CanfisParams, Evaluator, Premises, forward, params_from_dict, params_to_dict
from .data import Dataset, read_csv, read_dataset, read_mdf, write_csv, write_manifest
from .errors import (
    ConvergenceWarning,
    DataError,
    EbsError,
    ExtrapolationWarning,
    ModelFileError,
    NotFittedError,
)
from .estimator import CanfisRegressor
from .modelfile import load_model, save_model
from .narx import FreeRun, NarxModel, NarxStructure, Term, simulate
from .signals import SIGNALS, Signal
from .training import FitResult, fit_canfis

__version__ = "0.1.0"

__all__ = [
    "CanfisParams",
    "CanfisRegressor",
    "ConvergenceWarning",
    "Evaluator",
    "FitResult",
    "FreeRun",
    "NarxModel",
    "NarxStructure",
    "Premises",
    "Term",
    "fit_canfis",
    "forward",
    "load_model",
    "params_from_dict",
    "params_to_dict",
    "read_csv",
    "read_dataset",
    "read_mdf",
    "save_model",
    "simulate",
    "write_csv",
    "write_manifest",
    "DataError",
    "Dataset",
    "EbsError",
    "ExtrapolationWarning",
    "ModelFileError",
    "NotFittedError",
    "SIGNALS",
    "Signal",
    "__version__",
]
