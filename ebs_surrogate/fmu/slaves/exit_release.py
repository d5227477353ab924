"""Release pythonfmu 0.7.0's interpreter state before a Python host exits.

Shipped in every pythonfmu FMU's runtime package (standard library only).

pythonfmu 0.7.0's binary keeps its interpreter state in a function-local static
``std::shared_ptr`` and resets it again in a library destructor (``finalizePythonInterpreter``,
``__attribute__((destructor))``).  At process exit the static's own destructor runs first (from
``exit()``'s handlers) and frees the state; the library destructor then releases the freed block
once more.  Valgrind reports it as an invalid read in ``finalizePythonInterpreter`` of a block
freed in ``__run_exit_handlers``; whether glibc then aborts ("corrupted double-linked list") depends
on where the freed block lies, so any change of heap layout can turn a clean exit into SIGABRT.

In a Python host (fmpy, a Python script) the library's exported ``finalizePythonInterpreter`` can
be called earlier, from an :mod:`atexit` handler: Python runs those inside its own finalisation,
before ``exit()``'s handlers.  The shared pointer is then empty when both destructors run, and
neither releases anything.  The state only holds the host's interpreter, which pythonfmu did not
start in a Python host, so releasing it early has no other effect; instances still alive keep
their own reference.

Not done in a host where pythonfmu started the interpreter itself (a C host: ``sys.orig_argv``
is empty there).  There Python's exit handlers run inside the state's destructor, where calling
back into it would deadlock or release it twice; such hosts keep the abort at exit that the
README describes.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import sys
from pathlib import Path
from typing import Any

__all__ = ["release_at_exit"]

#: Libraries whose state release is registered, by path (also keeps their handles alive).
_REGISTERED: dict[str, Any] = {}
#: Answer per resources folder (every instantiate asks again).
_ANSWERS: dict[str, list[str]] = {}
_SUFFIXES = (".so", ".dylib")


def _python_host() -> bool:
    """Whether this interpreter belongs to a Python process (not one pythonfmu started)."""
    return sys.platform != "win32" and bool(getattr(sys, "orig_argv", None))


def release_at_exit(resources: str | os.PathLike[str] | None) -> list[str]:
    """Register the early state release for the FMU binary next to ``resources``.

    Parameters
    ----------
    resources : path-like or None
        The FMU's unpacked ``resources`` folder (pythonfmu's ``resources`` argument).

    Returns
    -------
    list of str
        Paths of the loaded FMU libraries now registered (empty in a C host, on Windows, where
        the binary exports no ``finalizePythonInterpreter``, or when nothing is loaded from
        there); registering the same library again does nothing.  Never raises.
    """
    if resources is None or not _python_host():
        return []
    known = _ANSWERS.get(str(resources))
    if known:
        return list(known)
    try:
        binaries = Path(resources).resolve().parent / "binaries"
        candidates = sorted(p for p in binaries.glob("*/*") if p.suffix in _SUFFIXES)
    except OSError:
        return []
    done = []
    for path in candidates:
        key = str(path)
        if key in _REGISTERED:
            done.append(key)
            continue
        try:  # RTLD_NOLOAD: a handle only to a library this process has loaded already
            lib = ctypes.CDLL(key, mode=os.RTLD_NOW | os.RTLD_NOLOAD)
            release = lib.finalizePythonInterpreter
        except (OSError, AttributeError):
            continue
        release.argtypes = []
        release.restype = None
        _REGISTERED[key] = lib
        atexit.register(release)
        done.append(key)
    _ANSWERS[str(resources)] = done
    return list(done)
