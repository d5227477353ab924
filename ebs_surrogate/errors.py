"""Exception and warning classes raised by ebs-surrogate."""

from __future__ import annotations

__all__ = [
    "EbsError",
    "DataError",
    "ModelFileError",
    "ScenarioError",
    "FmuError",
    "ConvergenceWarning",
    "ExtrapolationWarning",
]


class EbsError(Exception):
    """Base class of every error this package raises on purpose.

    Parameters
    ----------
    message : str
        One line naming the file, column, row or argument at fault.
    argument : str, optional
        The function argument at fault when the message starts with its name (e.g.
        ``"plant"``); the command line replaces that name with its flag (``--plant``).
    """

    def __init__(self, message: str = "", *, argument: str | None = None) -> None:
        super().__init__(message)
        self.argument = argument


class DataError(EbsError, ValueError):
    """A data file, array or option describing data is invalid.

    The message names the file, column, row or option at fault.
    """


class ModelFileError(EbsError, ValueError):
    """A model file is missing, truncated, tampered with or of another version."""


class ScenarioError(EbsError, ValueError):
    """A closed-loop scenario file or name is invalid."""


class FmuError(EbsError, RuntimeError):
    """An FMU could not be built, validated or does not expose the needed variables."""


class ConvergenceWarning(UserWarning):
    """An iterative solver stopped before reaching its tolerance."""


class ExtrapolationWarning(UserWarning):
    """Model inputs left the range seen in training."""
