"""The FMI 2.0 host of the conformance suite: FMU metadata (fmpy) and one raw ctypes instance.

Used by :mod:`.conformance`; every call goes through :meth:`Instance.call`, which counts and
classifies the status codes.
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass
from typing import Any

__all__ = [
    "OK",
    "WARNING",
    "DISCARD",
    "ERROR",
    "FATAL",
    "STATUS",
    "HOSTILE",
    "Var",
    "FmuInfo",
    "load_info",
    "Instance",
    "FatalStop",
    "short",
]


OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
STATUS = {0: "OK", 1: "Warning", 2: "Discard", 3: "Error", 4: "Fatal"}
HOSTILE = (math.nan, math.inf, -math.inf, 1e308, -1e308, 1e200, -1e200)


# -- the host -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Var:
    """One scalar variable of the model description."""

    name: str
    vr: int
    type: str
    causality: str
    start: Any


@dataclass
class FmuInfo:
    """What the suite needs to know of one FMU (read with fmpy)."""

    path: str
    unzip_dir: str
    guid: str
    identifier: str
    pythonfmu: bool
    ts: float
    can_state: bool
    can_serialize: bool
    variables: list[Var]

    def of(self, causality: str, type_: str | None = None) -> list[Var]:
        """The variables of ``causality`` (and of type ``type_``, if given), in order."""
        return [v for v in self.variables
                if v.causality == causality and (type_ is None or v.type == type_)]


def load_info(path: str, unzip_dir: str | None = None) -> FmuInfo:
    """Read the model description of ``path`` and extract it (once) to ``unzip_dir``.

    Parameters
    ----------
    path : str
        The ``.fmu`` file.
    unzip_dir : str, optional
        Where it was extracted (fmpy's ``extract`` into a temporary folder if not given).

    Returns
    -------
    FmuInfo

    Raises
    ------
    FmuError
        Naming ``path``: not an FMI 2.0 co-simulation FMU, an unreadable model description, no
        binary for this platform (the suite could run none of its calls), or an FMU that may
        be instantiated only once per process (the suite needs two instances).
    """
    from fmpy import extract

    from ..errors import FmuError
    from .host import check_binary, read_cosim_description

    md = read_cosim_description(path, path)
    if md.coSimulation.canBeInstantiatedOnlyOncePerProcess:
        raise FmuError(f"{path}: declares canBeInstantiatedOnlyOncePerProcess; the suite "
                       "compares instances side by side in one process (state, reset, pair, "
                       "illegal calls, memory) and cannot check it")
    unzip = unzip_dir or extract(path)
    check_binary(unzip, md.coSimulation.modelIdentifier, path)
    variables = []
    for sv in md.modelVariables:
        start: Any = sv.start
        if sv.type == "Real":
            start = float(start) if start is not None else 0.0
        elif sv.type == "Boolean":
            start = str(start).lower() in ("true", "1") if start is not None else False
        elif sv.type in ("Integer", "Enumeration"):
            start = int(start) if start is not None else 0
        variables.append(Var(sv.name, int(sv.valueReference), sv.type, sv.causality, start))
    de = md.defaultExperiment
    ts = float(de.stepSize) if de is not None and de.stepSize else 1e-3
    cs = md.coSimulation
    return FmuInfo(
        path=path, unzip_dir=unzip, guid=md.guid, identifier=cs.modelIdentifier,
        pythonfmu=(md.generationTool or "").startswith("PythonFMU"), ts=ts,
        can_state=bool(cs.canGetAndSetFMUstate), can_serialize=bool(cs.canSerializeFMUstate),
        variables=variables,
    )


_libc = ctypes.CDLL(None)
_libc.calloc.restype = ctypes.c_void_p
_libc.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
_libc.free.argtypes = [ctypes.c_void_p]


_MESSAGES: dict[str, list[tuple[int, str]]] = {}  # log messages by (unique) instance name
_CALLBACKS: list[Any] = []


def callbacks() -> Any:
    """One set of FMI callbacks for the process.

    fmpy's ``addLoggerProxy`` formats the variadic message in C and keeps a single Python logger
    per process, so messages are told apart by their (unique) instance name.
    """
    if _CALLBACKS:
        return _CALLBACKS[0]
    from fmpy.fmi2 import (
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
    )
    from fmpy.logging import addLoggerProxy

    def logger(env: Any, inst: Any, status: int, category: Any, message: bytes) -> None:
        name = (inst or b"").decode("utf-8", "replace")
        text = (message or b"").decode("utf-8", "replace")
        _MESSAGES.setdefault(name, []).append((int(status), text))

    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(lambda n, size: _libc.calloc(n, size))
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(lambda ptr: _libc.free(ptr))
    addLoggerProxy(ctypes.byref(cb))
    _CALLBACKS.append(cb)
    return cb


class Instance:
    """One FMU instance through fmpy's ``FMU2Slave``, with statuses instead of exceptions."""

    _count = 0

    def __init__(self, info: FmuInfo, name: str = "conf") -> None:
        from .host import instantiate_slave

        Instance._count += 1
        unique = f"{name}#{Instance._count}"
        self.info = info
        self.messages: list[tuple[int, str]] = []
        _MESSAGES[unique] = self.messages
        self.fmu = instantiate_slave(info.unzip_dir, info.guid, info.identifier,
                                     instance_name=unique, callbacks=callbacks(),
                                     logging_on=True)
        self.vr = {v.name: v.vr for v in info.variables}
        self.alive = True
        self.t = 0.0

    def call(self, fname: str, *args: Any) -> tuple[int, Any]:
        """Call ``FMU2Slave.fname``; return (status, result or None).

        Raises :class:`FatalStop` on ``fmi2Fatal``: no further call is allowed on any instance.
        """
        from fmpy.fmi1 import FMICallException

        try:
            return OK, getattr(self.fmu, fname)(*args)
        except FMICallException as exc:
            if int(exc.status) == FATAL:
                self.alive = False
                raise FatalStop(f"{fname}{short(args)} returned Fatal") from None
            return int(exc.status), None

    def serialized_state(self) -> tuple[int, Any]:
        """getFMUstate, serializeFMUstate of that state, freeFMUstate: (status, the bytes).

        A getFMUstate refused (above Warning) gives its status and None, with no further call.
        """
        st, state = self.call("getFMUstate")
        if st > WARNING:
            return st, None
        st, blob = self.call("serializeFMUstate", state)
        self.call("freeFMUstate", state)
        return st, blob

    def set_serialized_state(self, blob: bytes) -> int:
        """deSerializeFMUstate ``blob``, setFMUstate with the result, freeFMUstate: the status
        of the deSerializeFMUstate refused (above Warning, with no further call), else of
        setFMUstate."""
        st, state = self.call("deSerializeFMUstate", blob)
        if st > WARNING:
            return st
        st = self.call("setFMUstate", state)[0]
        self.call("freeFMUstate", state)
        return st

    def errors_since(self, mark: int) -> int:
        """How many messages of status Error or worse the FMU logged from ``messages[mark]`` on."""
        return sum(1 for st, _ in self.messages[mark:] if st >= ERROR)

    def start(self, t0: float = 0.0, params: dict[str, Any] | None = None,
              stop: float | None = None) -> int:
        """setupExperiment (with a stop time unless ``stop`` is None), initialization with
        ``params``; worst status."""
        worst = self.call("setupExperiment", None, t0, stop)[0]
        worst = max(worst, self.call("enterInitializationMode")[0])
        for name, value in (params or {}).items():
            kind = "setBoolean" if isinstance(value, bool) else "setReal"
            worst = max(worst, self.call(kind, [self.vr[name]], [value])[0])
        return max(worst, self.call("exitInitializationMode")[0])

    def outputs(self) -> tuple[int, list[float]]:
        """The worst status and the values of every output: Real, then Integer (and
        Enumeration), then Boolean ones, so that the comparisons of the episodes see an FMU
        whose outputs are not all Real."""
        vrs = [v.vr for v in self.info.of("output", "Real")]
        st, vals = self.call("getReal", vrs)
        out = list(vals) if vals is not None else []
        ints = [v.vr for v in self.info.variables
                if v.causality == "output" and v.type in ("Integer", "Enumeration")]
        bools = [v.vr for v in self.info.of("output", "Boolean")]
        for getter, refs in (("getInteger", ints), ("getBoolean", bools)):
            if refs:
                gst, got = self.call(getter, refs)
                st = max(st, gst)
                if got is not None:
                    out.extend(float(x) for x in got)
        return st, out

    def close(self) -> None:
        """terminate and freeInstance, once; nothing after a fatal answer."""
        if self.alive:
            self.call("terminate")
            self.fmu.freeInstance()
            self.alive = False
            _MESSAGES.pop(self.fmu.instanceName, None)


class FatalStop(Exception):
    """An FMU answered fmi2Fatal; the episode ends without touching its instances again."""


def short(args: tuple[Any, ...]) -> str:
    """Call arguments for a message, in parentheses and cut at 80 characters: numbers and lists
    as they are, others by type name."""
    text = ", ".join(repr(a) if isinstance(a, int | float | list) else type(a).__name__
                     for a in args)
    return f"({text[:80]})"
