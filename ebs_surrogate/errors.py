"""Exception and warning classes raised by ebs-surrogate."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

__all__ = [
    "EbsError",
    "naming_argument",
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
        The function argument the message names: either the message starts with it
        (``"plant x.fmu: FMU not found"``) or names it in backticks (``"... pass
        `sample_time`"``).  The command line replaces that name with its flag (``--plant``,
        ``--sample-time``), so library messages never spell command-line flags.
    """

    def __init__(self, message: str = "", *, argument: str | None = None) -> None:
        super().__init__(message)
        self.argument = argument


@contextlib.contextmanager
def naming_argument(argument: str) -> Iterator[None]:
    """Mark errors raised inside the block whose message starts with ``argument`` as naming it.

    For code that labels a thing in messages by the argument it came from (``"plant x.fmu"``)
    and hands the label to helpers that raise plain :class:`EbsError`: an error without an
    :attr:`EbsError.argument` whose message starts with ``argument`` followed by a space or a
    colon gets ``argument`` set; every other exception passes unchanged.
    """
    try:
        yield
    except EbsError as exc:
        text = str(exc)
        if exc.argument is None and text.startswith(argument) and \
                text[len(argument):len(argument) + 1] in (" ", ":"):
            exc.argument = argument
        raise


class DataError(EbsError, ValueError):
    """A data file, array or argument describing data is invalid.

    The message names the file, column, row or argument at fault.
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
