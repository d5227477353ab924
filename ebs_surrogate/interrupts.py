"""Interrupts that arrive while Python code of a pythonfmu FMU runs in this process.

A pythonfmu FMU runs its slave in the caller's interpreter.  A Ctrl-C or SIGTERM that arrives
while the slave steps raises inside the slave, and the FMU's C layer turns every exception
into ``fmi2Fatal``: the caller sees a failed FMU call, and a closed-loop run would end as a
failed run (exit 1, results written) instead of an interrupted one (exit 130 or 143, nothing
written).  The command line's signal handlers therefore record each signal here
(:func:`arrived`) before they raise, and the FMU host calls :func:`raise_pending` when a call
fails, so the interrupt wins over the failure it caused.
"""

from __future__ import annotations

__all__ = ["Terminated", "arrived", "clear", "raise_pending"]


class Terminated(BaseException):
    """SIGTERM arrived: unwind (running every cleanup); the command line exits 143."""


_pending: list[type[BaseException]] = []


def arrived(kind: type[BaseException]) -> None:
    """Record that a signal handler is about to raise ``kind``."""
    _pending.append(kind)


def raise_pending() -> None:
    """Raise the last recorded interrupt (and forget them all); nothing when there is none."""
    if _pending:
        kind = _pending[-1]
        _pending.clear()
        raise kind()


def clear() -> None:
    """Forget recorded interrupts (at the start of a command)."""
    _pending.clear()
