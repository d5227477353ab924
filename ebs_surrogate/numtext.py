"""Numbers written on the command line: plain ASCII decimals only.

Python's ``int()`` and ``float()`` also read ``1_0`` as 10 and digits of other scripts
(``٣`` as 3), so a typo in an option could become another number without a word.  The
command-line parsers read numbers through :func:`parse_int` and :func:`parse_float`.
"""

from __future__ import annotations

import argparse

__all__ = ["parse_int", "parse_float", "integer", "number"]


def _plain(text: str, expected: str) -> str:
    if "_" in text or not text.isascii():
        raise ValueError(f"expected {expected}, got {text!r}")
    return text


def parse_int(text: str, expected: str = "an integer") -> int:
    """The integer ``text`` is written as (ASCII digits, optional sign and surrounding spaces).

    Raises
    ------
    ValueError
        ``"expected <expected>, got '<text>'"`` for anything else (``1_0``, ``1.0``, ``٣``).
    """
    try:
        return int(_plain(text, expected))
    except ValueError:
        raise ValueError(f"expected {expected}, got {text!r}") from None


def parse_float(text: str, expected: str = "a number") -> float:
    """The float ``text`` is written as (``float()``'s forms, ASCII and without ``_``).

    ``nan`` and ``inf`` are read as ``float()`` reads them; the caller checks the range.

    Raises
    ------
    ValueError
        ``"expected <expected>, got '<text>'"`` for anything else.
    """
    try:
        return float(_plain(text, expected))
    except ValueError:
        raise ValueError(f"expected {expected}, got {text!r}") from None


def integer(text: str) -> int:
    """An argparse type: :func:`parse_int`, its message as argparse's error."""
    try:
        return parse_int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def number(text: str) -> float:
    """An argparse type: :func:`parse_float`, its message as argparse's error."""
    try:
        return parse_float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
