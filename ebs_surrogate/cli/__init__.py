"""The ``ebs-surrogate`` command line: one module per command group; :func:`main` runs it."""

from __future__ import annotations

from .main import PROG, build_parser, main

__all__ = ["PROG", "build_parser", "main"]
