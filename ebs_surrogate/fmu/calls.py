"""Per-sample FMI calls of one fmpy ``FMU2Slave``: ``fmi2SetReal``, ``fmi2DoStep``, ``fmi2Get*``.

Part of the one FMU host (:mod:`ebs_surrogate.fmu.host`).  :class:`RealCalls` calls the
``FMU2Slave``'s shared library with value references, values and scalars allocated once as
ctypes objects.  fmpy's ``setReal``/``getReal`` build ctypes arrays from Python lists at every
call, and its ``fmi2*`` methods add two Python calls and a call-logger check around the C
function; at one controller sample that costs more than the native surrogate's step.  Every
call's status is still checked (above Warning raises :class:`FmuCallError`, as fmpy's
``FMICallException``).  When an fmpy call logger is set on the slave, the calls go through
fmpy's methods so that they are logged.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

__all__ = ["FATAL", "FmuCallError", "RealCalls", "status_label"]


class FmuCallError(RuntimeError):
    """An FMI call returned a status above Warning (``status``: 2 Discard, 3 Error, 4 Fatal)."""

    def __init__(self, function: str, status: int) -> None:
        label = _STATUS[status] if 0 <= status < len(_STATUS) else "illegal return code"
        if status == FATAL:
            super().__init__(f"{function} returned fmi2Fatal (status 4); the FMU is not "
                             "called again.")
        else:
            super().__init__(f"{function} failed with status {status} ({label}).")
        self.function = function
        self.status = int(status)


_STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")
#: The status ``fmi2Fatal``: after it no function of the FMU may be called (FMI 2.0.5, 2.1.3),
#: not even ``fmi2Terminate``, ``fmi2Reset`` or ``fmi2FreeInstance``.
FATAL = 4


def status_label(status: int) -> str:
    """Name of an FMI 2.0 status code (``"ok"`` ... ``"pending"``), else the number itself."""
    return _STATUS[status] if 0 <= status < len(_STATUS) else str(status)


class RealCalls:
    """Per-sample ``fmi2SetReal`` / ``fmi2DoStep`` / ``fmi2GetReal`` of one ``FMU2Slave``.

    Parameters
    ----------
    fmu : fmpy.fmi2.FMU2Slave
        An instantiated slave.
    inputs, outputs : sequence of int
        Value references of the Real inputs set and the Real outputs read.
    flags : sequence of int
        Value references of Boolean outputs read by :meth:`get_flags`.

    Attributes
    ----------
    u, y : ctypes arrays of fmi2Real
        Input and output buffers: write ``u`` then :meth:`set_inputs`; :meth:`get_outputs`
        fills ``y``.
    f : ctypes array of fmi2Boolean
        Filled by :meth:`get_flags`.

    Notes
    -----
    Each method raises :class:`FmuCallError` when the FMU answers Discard, Error or Fatal; a
    Warning passes (as with fmpy's own methods).  The C functions are called with every
    argument already a ctypes object of the FMI 2.0 type (component pointer, value-reference
    and value arrays, ``size_t`` counts, ``fmi2Real`` time and step, ``fmi2Boolean``), so
    ctypes converts nothing per call; that halves the cost of a call against declared
    ``argtypes``.
    """

    def __init__(self, fmu: Any, inputs: Sequence[int], outputs: Sequence[int],
                 flags: Sequence[int] = ()) -> None:
        from ctypes import c_int, c_size_t, c_void_p

        from fmpy.fmi2 import fmi2Boolean, fmi2Real, fmi2True, fmi2ValueReference

        self.component = c_void_p(fmu.component)
        self.n_in, self.n_out, self.n_flags = len(inputs), len(outputs), len(flags)
        self._n_in, self._n_out = c_size_t(self.n_in), c_size_t(self.n_out)
        self._n_flags = c_size_t(self.n_flags)
        self.vr_in = (fmi2ValueReference * max(self.n_in, 1))(*inputs)
        self.vr_out = (fmi2ValueReference * max(self.n_out, 1))(*outputs)
        self.vr_flags = (fmi2ValueReference * max(self.n_flags, 1))(*flags)
        self.u = (fmi2Real * max(self.n_in, 1))()
        self.y = (fmi2Real * max(self.n_out, 1))()
        self.f = (fmi2Boolean * max(self.n_flags, 1))()
        # communication point and step size of the next bound do_step (see bound())
        self.t, self.h = fmi2Real(0.0), fmi2Real(0.0)
        self._t, self._h, self._true = fmi2Real(0.0), fmi2Real(0.0), fmi2Boolean(fmi2True)
        if fmu.fmiCallLogger is not None:  # keep fmpy's call log: its methods log each call
            self._set_real = _status_of(fmu, "fmi2SetReal")
            self._get_real = _status_of(fmu, "fmi2GetReal")
            self._get_bool = _status_of(fmu, "fmi2GetBoolean")
            self._do_step = _status_of(fmu, "fmi2DoStep")
            return
        dll = fmu.dll
        # Own function objects (``dll[name]`` makes a new one each time; fmpy's keep their
        # argtypes), called with ctypes arguments only.
        self._set_real, self._get_real = dll["fmi2SetReal"], dll["fmi2GetReal"]
        self._get_bool, self._do_step = dll["fmi2GetBoolean"], dll["fmi2DoStep"]
        for f in (self._set_real, self._get_real, self._get_bool, self._do_step):
            f.restype = c_int

    def set_inputs(self) -> None:
        """``fmi2SetReal`` of the inputs from :attr:`u`."""
        st = self._set_real(self.component, self.vr_in, self._n_in, self.u)
        if st > 1:
            raise FmuCallError("fmi2SetReal", st)

    def do_step(self, t: float, h: float) -> None:
        """``fmi2DoStep(t, h, noSetFMUStatePriorToCurrentPoint=True)``."""
        self._t.value = t
        self._h.value = h
        st = self._do_step(self.component, self._t, self._h, self._true)
        if st > 1:
            raise FmuCallError("fmi2DoStep", st)

    def get_outputs(self) -> Any:
        """``fmi2GetReal`` of the outputs into :attr:`y`; returns :attr:`y`."""
        st = self._get_real(self.component, self.vr_out, self._n_out, self.y)
        if st > 1:
            raise FmuCallError("fmi2GetReal", st)
        return self.y

    def get_flags(self) -> Any:
        """``fmi2GetBoolean`` of the flags into :attr:`f`; returns :attr:`f`."""
        st = self._get_bool(self.component, self.vr_flags, self._n_flags, self.f)
        if st > 1:
            raise FmuCallError("fmi2GetBoolean", st)
        return self.f

    def bound(self) -> tuple[Any, Any, Any, Any]:
        """The four calls with their arguments bound, for a hot loop; each returns the status.

        ``(set_inputs(), do_step(), get_outputs(), get_flags())``: ``do_step`` steps from the
        communication point :attr:`t` by :attr:`h` (set ``t.value`` and ``h.value`` first).
        The caller must check each status (above 1 is a failure, see :class:`FmuCallError`).
        """
        from functools import partial

        comp = self.component
        return (partial(self._set_real, comp, self.vr_in, self._n_in, self.u),
                partial(self._do_step, comp, self.t, self.h, self._true),
                partial(self._get_real, comp, self.vr_out, self._n_out, self.y),
                partial(self._get_bool, comp, self.vr_flags, self._n_flags, self.f))


def _status_of(fmu: Any, name: str) -> Any:
    """fmpy's method ``name`` of ``fmu`` as a function returning the status (for logging)."""
    method = getattr(fmu, name)

    def call(*args: Any) -> int:
        args = tuple(a.value if hasattr(a, "value") else a for a in args)
        try:
            return int(method(*args) or 0)
        except Exception as exc:  # fmpy's FMICallException
            return int(getattr(exc, "status", 3))

    return call
