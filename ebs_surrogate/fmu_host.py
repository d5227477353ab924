"""The one FMU host: FMI 2.0 co-simulation FMUs stepped through fmpy's ``FMU2Slave``.

Every place of the package that steps an FMU goes through this module: the closed-loop plants
(:class:`ebs_surrogate.harness.FmuPlant`, and with it ``closed-loop --plant`` and ``fidelity``)
and controllers (:class:`ebs_surrogate.controller_io.FmuController`), the output check of an
exported FMU (:func:`ebs_surrogate.fmu_check.step_fmu`, used by the demo) and the conformance
suite (:mod:`ebs_surrogate.fmu_conformance`, which makes its instances with
:func:`instantiate_slave`).

* :func:`read_cosim_description` reads a model description with fmpy and checks it is FMI 2.0
  co-simulation; :func:`instantiate_slave` makes and instantiates fmpy's ``FMU2Slave`` from an
  extracted FMU (fmpy's ``instantiate_fmu`` gives no instance name and builds fresh logger
  callbacks per instance, which the conformance suite cannot use: it tells the messages of
  several instances apart by name through one set of callbacks).
* :class:`CoSimFmu` binds *ports* -- roles the harness knows (e.g. ``plunger_cmd`` in mm) -- to
  FMU variables by name; the variable's unit, read from the model description, is converted
  exactly to the harness unit (:func:`ebs_surrogate.units.conversion`).
* :class:`RealCalls` is for stepping at every sample: ``fmi2SetReal``, ``fmi2DoStep``,
  ``fmi2GetReal`` and ``fmi2GetBoolean`` of the ``FMU2Slave``'s shared library with value
  references and value buffers allocated once.  fmpy's ``setReal``/``getReal`` build ctypes
  arrays from Python lists at every call, and its ``fmi2*`` methods add two Python calls and a
  call-logger check around the C function; at one controller sample that costs more than the
  native surrogate's step.  Every call's status is still checked (above Warning raises
  :class:`FmuCallError`, as fmpy's ``FMICallException``).  When an fmpy call logger is set on
  the slave, the calls go through fmpy's methods so that they are logged.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import FmuError
from .units import Conversion, conversion

__all__ = [
    "Port",
    "CoSimFmu",
    "RealCalls",
    "FmuCallError",
    "read_cosim_description",
    "instantiate_slave",
    "parse_map",
    "variable_unit",
]


@dataclass(frozen=True)
class Port:
    """A harness signal bound to an FMU variable.

    Attributes
    ----------
    role : str
        Harness name (``"plunger_cmd"``).
    causality : {"input", "output"}
        Seen from the FMU.
    unit : str or None
        Harness unit; ``None`` takes the variable's values as they are (no conversion).
    """

    role: str
    causality: str
    unit: str | None


def parse_map(text: str | Mapping[str, Any] | None, defaults: Mapping[str, str], *, option: str
              ) -> dict[str, str]:
    """Parse ``role=variable,...`` (or a TOML ``[map]`` table) into role -> FMU variable name.

    Parameters
    ----------
    text : str or mapping or None
        The map; roles it does not mention keep their entry of ``defaults``.
    defaults : mapping of str to str
        Every known role and its default variable.
    option : str
        Named in error messages.

    Raises
    ------
    FmuError
        Naming ``option`` on an unknown role, a missing ``=`` or an empty name.
    """
    out = dict(defaults)
    roles = list(defaults)
    if text is None:
        return out
    if isinstance(text, Mapping):
        pairs = list(text.items())
    else:
        pairs = []
        for item in (t.strip() for t in text.split(",")):
            if not item:
                continue
            if "=" not in item:
                raise FmuError(f"{option}: expected ROLE=VARIABLE, got {item!r}")
            key, value = item.split("=", 1)
            pairs.append((key.strip(), value.strip()))
    for key, value in pairs:
        if key not in out:
            raise FmuError(f"{option}: unknown role `{key}`; known: {', '.join(roles)}")
        if not isinstance(value, str) or not value:
            raise FmuError(f"{option}: `{key}` needs a variable name")
        out[key] = value
    return out


def variable_unit(var: Any) -> str:
    """Unit of an fmpy ``ScalarVariable`` (its own, else its declared type's), or ``""``."""
    unit = getattr(var, "unit", None)
    if not unit and getattr(var, "declaredType", None) is not None:
        unit = getattr(var.declaredType, "unit", None)
    return str(unit or "")


class CoSimFmu:
    """An instantiated FMI 2.0 co-simulation FMU with ports bound by name.

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file.
    ports : sequence of Port
        Harness signals the FMU must provide.
    names : mapping of str to str
        Role -> FMU variable name (roles not in it use their own name).
    what : str
        How the FMU is named in messages (``"--plant model.fmu"``).
    instance_name : str
        FMI instance name.

    Raises
    ------
    FmuError
        Unreadable FMU, not FMI 2.0 co-simulation, missing or wrongly declared variables, or a
        unit that cannot be converted exactly (all problems listed at once, one line).
    """

    def __init__(self, path: str | Path, ports: Sequence[Port], names: Mapping[str, str], *,
                 what: str, instance_name: str) -> None:
        from fmpy import extract

        self.path = Path(path)
        self.what = what
        md = read_cosim_description(self.path, what)
        problems: list[str] = []
        variables = {v.name: v for v in md.modelVariables}
        self.conversions: dict[str, Conversion] = {}
        self.refs: dict[str, int] = {}
        for port in ports:
            name = names.get(port.role, port.role)
            label = f"`{name}`" if name == port.role else f"`{name}` (for {port.role})"
            var = variables.get(name)
            if var is None:
                problems.append(f"missing {port.causality} {label}")
                continue
            if var.causality != port.causality or var.type != "Real":
                problems.append(
                    f"{label} is a {var.type} {var.causality}, expected a Real {port.causality}"
                )
                continue
            unit = variable_unit(var)
            try:
                self.conversions[port.role] = (
                    Conversion(unit, unit) if port.unit is None
                    else conversion(unit, port.unit, variable=f"variable {label}")
                )
            except FmuError as exc:
                problems.append(str(exc))
            self.refs[port.role] = var.valueReference
        if problems:
            raise FmuError(f"{what}: " + "; ".join(problems))
        self.model_description = md
        self.variables = variables
        step = md.defaultExperiment.stepSize if md.defaultExperiment else None
        self.step_size: float | None = float(step) if step is not None else None
        self._tmp = tempfile.mkdtemp(prefix="ebs-fmu-")
        self.fmu: Any = None
        self.initialised = False
        try:
            unzip = extract(str(self.path), unzipdir=self._tmp)
            self.fmu = instantiate_slave(unzip, md.guid, md.coSimulation.modelIdentifier,
                                         instance_name=instance_name)
        except Exception as exc:
            self.close()
            raise FmuError(f"{what}: cannot instantiate the FMU: {exc}") from None

    def real_calls(self, inputs: Sequence[str], outputs: Sequence[str],
                   flags: Sequence[str] = ()) -> RealCalls:
        """:class:`RealCalls` for these port roles (and Boolean outputs named in ``flags``).

        Raises
        ------
        FmuError
            If the FMU is closed or a flag is not a Boolean variable.
        """
        if self.fmu is None:
            raise FmuError(f"{self.what}: the FMU is closed")
        flag_refs = []
        for name in flags:
            var = self.variables.get(name)
            if var is None or var.type != "Boolean":
                raise FmuError(f"{self.what}: `{name}` is not a Boolean variable")
            flag_refs.append(int(var.valueReference))
        return RealCalls(self.fmu, [self.refs[r] for r in inputs],
                         [self.refs[r] for r in outputs], flag_refs)

    def substeps(self, dt: float) -> int:
        """How many ``doStep`` calls of the FMU's step size make one sample ``dt``.

        Raises
        ------
        FmuError
            If the FMU's DefaultExperiment ``stepSize`` does not divide ``dt``.
        """
        if self.step_size is None:
            return 1
        h = self.step_size
        ratio = dt / h if h > 0 else math.nan
        if not (ratio >= 1 - 1e-9 and abs(ratio - round(ratio)) < 1e-6):
            raise FmuError(
                f"{self.what} has DefaultExperiment stepSize {h:g} s, which does not divide the "
                f"controller sample time {dt:g} s"
            )
        return int(round(ratio))

    def initialise(self, start_values: Mapping[int, float] | None = None) -> None:
        """(Re-)initialise at time 0 (``fmi2Reset`` first if it ran before).

        Raises
        ------
        FmuError
            If the FMU refuses to initialise.
        """
        from fmpy.fmi1 import FMICallException

        if self.fmu is None:
            raise FmuError(f"{self.what}: the FMU is closed")
        try:
            if self.initialised:
                self.fmu.reset()
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
            if start_values:
                self.fmu.setReal(list(start_values), list(start_values.values()))
            self.fmu.exitInitializationMode()
        except FMICallException as exc:
            raise FmuError(f"{self.what} failed to initialise: {exc}") from None
        self.initialised = True

    def close(self) -> None:
        """Terminate and free the instance; delete the unpacked files."""
        fmu, self.fmu = self.fmu, None
        if fmu is not None:
            try:
                if self.initialised:
                    fmu.terminate()
            except Exception:  # noqa: S110 - best effort while tearing down a failed FMU
                pass
            try:
                fmu.freeInstance()
            except Exception:  # noqa: S110
                pass
        shutil.rmtree(self._tmp, ignore_errors=True)


class FmuCallError(RuntimeError):
    """An FMI call returned a status above Warning (``status``: 2 Discard, 3 Error, 4 Fatal)."""

    def __init__(self, function: str, status: int) -> None:
        label = _STATUS[status] if 0 <= status < len(_STATUS) else "illegal return code"
        super().__init__(f"{function} failed with status {status} ({label}).")
        self.function = function
        self.status = int(status)


_STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")


def read_cosim_description(path: str | Path, what: str) -> Any:
    """fmpy's model description of an FMI 2.0 co-simulation FMU.

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file.
    what : str
        How the FMU is named in messages.

    Raises
    ------
    FmuError
        If the file is missing or unreadable, or not FMI 2.0 co-simulation.
    """
    from fmpy import read_model_description

    if not Path(path).is_file():
        raise FmuError(f"{what}: FMU not found")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises many types for a bad archive
        raise FmuError(f"{what}: cannot read the FMU: {exc}") from None
    problems: list[str] = []
    if md.fmiVersion != "2.0":
        problems.append(f"FMI version {md.fmiVersion} (need 2.0)")
    if md.coSimulation is None:
        problems.append("no co-simulation interface")
    if problems:
        raise FmuError(f"{what}: " + "; ".join(problems))
    return md


def instantiate_slave(unzip_dir: str | Path, guid: str, model_identifier: str, *,
                      instance_name: str, callbacks: Any = None, logging_on: bool = False) -> Any:
    """fmpy ``FMU2Slave`` of an extracted co-simulation FMU, instantiated.

    Parameters
    ----------
    unzip_dir : path-like
        Where the FMU was extracted (``fmpy.extract``).
    guid, model_identifier : str
        From the model description (``guid``, ``coSimulation.modelIdentifier``).
    instance_name : str
        FMI instance name.
    callbacks : fmi2CallbackFunctions, optional
        Passed to ``fmi2Instantiate`` (fmpy's default logger when ``None``).
    logging_on : bool
        ``loggingOn`` of ``fmi2Instantiate``.

    Returns
    -------
    fmpy.fmi2.FMU2Slave
    """
    from fmpy.fmi2 import FMU2Slave

    fmu = FMU2Slave(guid=guid, unzipDirectory=str(unzip_dir), modelIdentifier=model_identifier,
                    instanceName=instance_name)
    fmu.instantiate(callbacks=callbacks, loggingOn=logging_on)
    return fmu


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
