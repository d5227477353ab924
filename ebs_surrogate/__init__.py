"""ebs-surrogate: CANFIS neuro-fuzzy surrogate models of electrohydraulic brake modules."""

from __future__ import annotations

from .data import Dataset
from .errors import (
    ConvergenceWarning,
    DataError,
    EbsError,
    ExtrapolationWarning,
    ModelFileError,
    NotFittedError,
)
from .signals import SIGNALS, Signal

__version__ = "0.1.0"

__all__ = [
    "ConvergenceWarning",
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
