"""ebs-surrogate: CANFIS neuro-fuzzy surrogate models of electrohydraulic brake modules."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

from .canfis import CanfisParams, Evaluator, Premises, forward, params_from_dict, params_to_dict
from .data import Dataset, read_csv, read_dataset, read_mdf, write_csv, write_manifest
from .errors import (
    ConvergenceWarning,
    DataError,
    EbsError,
    ExtrapolationWarning,
    ModelFileError,
)
from .modelfile import load_model, save_model
from .narx import FreeRun, NarxModel, NarxStructure, Term, simulate
from .signals import SIGNALS, Signal
from .training import FitResult, fit_canfis

if TYPE_CHECKING:
    from sklearn.exceptions import NotFittedError

    from .estimator import CanfisRegressor

try:
    __version__ = version("ebs-surrogate")
except PackageNotFoundError:  # pragma: no cover - running from a source tree never installed
    __version__ = "0+unknown"

# scikit-learn takes seconds to import: the estimator is loaded on first use only.
_LAZY = {
    "CanfisRegressor": ("ebs_surrogate.estimator", "CanfisRegressor"),
    "NotFittedError": ("sklearn.exceptions", "NotFittedError"),
}


def __getattr__(name: str) -> Any:
    """Load :class:`CanfisRegressor` and scikit-learn's ``NotFittedError`` on first access."""
    if name in _LAZY:
        import importlib

        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module `ebs_surrogate` has no attribute `{name}`")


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
