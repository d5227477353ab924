"""Entry script of an ebs-surrogate surrogate FMU: the file pythonfmu's binary loads.

It is deliberately tiny.  On every ``fmi2Instantiate`` the pythonfmu 0.7.0 binary re-executes
this whole file to find the slave class, never frees the class object that execution creates, and
drops one reference to this module's globals.  So the real class lives in the runtime package
(imported once, cached), this file only defines an almost empty subclass, and that subclass holds
exactly one function (which references the module globals and so rebalances the lost reference).
``fmu_export`` replaces ``RUNTIME`` with the content-hashed runtime package of the FMU.
"""

from __future__ import annotations

import importlib
from typing import Any

RUNTIME = "ebs_runtime"

_Base: Any = importlib.import_module(f"{RUNTIME}.surrogate_slave").SurrogateSlave


class EbsSurrogateSlave(_Base):
    """The FMI 2.0 co-simulation slave class (all behaviour inherited)."""

    def terminate(self) -> None:
        _Base.terminate(self)
