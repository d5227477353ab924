"""The controller under test, from ``controller`` (a name, an FMU, a file or a factory).

On the command line that is ``--controller`` (and ``--controller-map`` for ``controller_map``);
messages name the arguments and the command line shows the flags.

* a **name** -- ``nominal`` or ``detuned`` (:mod:`ebs_surrogate.closedloop.controllers`);
* an **FMU** -- any FMI 2.0 co-simulation FMU with Real inputs for the pressure reference and the
  measured pressure (bar) and a Real output for the plunger command (mm), mapped by name (roles
  ``ref``, ``measured``, ``command``; defaults ``pressure_demand``, ``actuator_pressure``,
  ``plunger_cmd``) and converted exactly from the units in its model description.  Its
  DefaultExperiment ``stepSize`` is the controller's sample time (the scenario's if it has none).
  At every sample the master sets the inputs, calls ``doStep(t_k, Ts)`` and applies the output
  over ``[t_k, t_k + Ts)``: measure, compute, actuate, as
  :func:`ebs_surrogate.closedloop.harness.run_closed_loop` does with an in-process controller;
* a **controller file** (``.toml``, :mod:`.controller_file`), which may also name
  an FMU (``fmu = "..."`` and a ``[map]`` table);
* a **factory** ``package.module:function`` returning an object with ``update(reference,
  measured) -> command``, ``reset()`` and ``sample_time``.  The current directory is searched
  first, as ``python -m`` would.  ``update`` must take two numbers and return a number (checked
  with one call when the controller is opened).

:func:`open_controller` checks the specification at once (bad input raises an
:class:`~ebs_surrogate.errors.EbsError` with a one-line message) and returns a
:class:`ControllerSource`, which hands out a controller for each scenario's sample time.
"""

from __future__ import annotations

import importlib
import inspect
import math
import numbers
import os
import re
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FmuError, ScenarioError, naming_argument
from ..fmu.host import CoSimFmu, FmuCallError, Port, parse_map
from ..units import SAMPLE_TIME
from .controller_file import build_controller, read_controller_file
from .controllers import CONTROLLERS, make_controller
from .harness import Controller, ControllerStepError
from .scenario_model import check_sample_time

__all__ = [
    "ControllerSource",
    "FmuController",
    "CheckedController",
    "open_controller",
    "CONTROLLER_ROLES",
    "DEFAULT_CONTROLLER_NAMES",
]

#: Roles of a controller FMU's variables, with the harness units.
CONTROLLER_ROLES: dict[str, tuple[str, str]] = {
    "ref": ("input", "bar"),
    "measured": ("input", "bar"),
    "command": ("output", "mm"),
}
#: Default FMU variable of each role.
DEFAULT_CONTROLLER_NAMES: dict[str, str] = {
    "ref": "pressure_demand",
    "measured": "actuator_pressure",
    "command": "plunger_cmd",
}
_FACTORY = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")
#: What user code (a factory's module and object) may raise: any exception, and SystemExit --
#: ``sys.exit()`` in a controller fails the controller, it does not end ebs-surrogate.
#: KeyboardInterrupt (Ctrl-C) is let through.
_USER_ERRORS = (Exception, SystemExit)


class FmuController:
    """A controller FMU stepped through fmpy (see the module docstring).

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file.
    names : mapping of str to str, optional
        Role (``ref``, ``measured``, ``command``) -> FMU variable name.
    sample_time : float
        Used if the FMU states no DefaultExperiment ``stepSize``.
    what : str
        How the FMU is named in messages.
    """

    def __init__(self, path: str | Path, *, names: Mapping[str, str] | None = None,
                 sample_time: float = SAMPLE_TIME, what: str | None = None) -> None:
        ports = [Port(role, c, unit) for role, (c, unit) in CONTROLLER_ROLES.items()]
        self.path = Path(path)
        self.name = self.path.stem
        self._host = CoSimFmu(path, ports, names or DEFAULT_CONTROLLER_NAMES,
                              what=what or f"controller FMU {self.path}",
                              instance_name="controller")
        host = self._host
        self.sample_time = host.step_size if host.step_size is not None else float(sample_time)
        self._calls = host.real_calls(["ref", "measured"], ["command"])
        self._c_ref, self._c_meas = host.conversions["ref"], host.conversions["measured"]
        self._c_cmd = host.conversions["command"]
        self._t, self._k = 0.0, 0

    def reset(self) -> None:
        """(Re-)initialise the FMU at time 0 (``fmi2Reset`` after the first run).

        Raises
        ------
        FmuError
            If the FMU refuses its first initialisation (it cannot run at all: bad input).
        ControllerStepError
            If it refuses a re-initialisation after a run: that run fails, as when a step
            fails (a suite goes on, or stops after ``fmi2Fatal``).
        """
        again = self._host.initialised
        try:
            self._host.initialise()
        except FmuError as exc:
            if not again:
                raise
            raise ControllerStepError(str(exc), status=4 if self._host.fatal else 3) from None
        self._t, self._k = 0.0, 0

    def update(self, reference_bar: float, measured_bar: float) -> float:
        """Set the inputs, ``doStep(t_k, Ts)``, return the command (mm)."""
        calls = self._calls
        buf = calls.u
        buf[0] = self._c_ref.backward(float(reference_bar))
        buf[1] = self._c_meas.backward(float(measured_bar))
        try:
            calls.set_inputs()
            calls.do_step(self._t, self.sample_time)
            u = calls.get_outputs()[0]
        except FmuCallError as exc:
            self._host.note_status(exc.status)
            raise ControllerStepError(f"{self._host.what}: {exc}", status=exc.status) from None
        self._k += 1
        self._t = self._k * self.sample_time
        return self._c_cmd.forward(float(u))  # run_closed_loop refuses a non-finite one

    def close(self) -> None:
        """Free the FMU instance."""
        self._host.close()


class CheckedController:
    """Wraps a user's controller object: a non-finite command or an exception stops the run."""

    def __init__(self, inner: Any, label: str) -> None:
        self.inner = inner
        try:
            self.name = str(getattr(inner, "name", label))
        except _USER_ERRORS:  # a `name` property that raises: the label names it
            self.name = label
        self._label = label
        self.sample_time = _sample_time(inner, label)

    def reset(self) -> None:
        """Reset the wrapped controller.

        Raises
        ------
        ControllerStepError
            If its ``reset()`` raises (``sys.exit()`` too): the run fails, as when
            ``update()`` raises.
        """
        try:
            self.inner.reset()
        except _USER_ERRORS as exc:
            raise ControllerStepError(f"{self._label}: reset() raised {exc!r}") from None

    def update(self, reference_bar: float, measured_bar: float) -> float:
        """The wrapped controller's command (mm), checked to be a number (``run_closed_loop``
        stops on a non-finite one, whatever the controller)."""
        try:
            out = self.inner.update(reference_bar, measured_bar)
        except _USER_ERRORS as exc:  # sys.exit() in a controller ends its run only
            raise ControllerStepError(f"{self._label}: update() raised {exc!r}") from None
        try:
            return _command(out)
        except TypeError:
            raise ControllerStepError(f"{self._label}: update() returned {out!r}, not a "
                                      "number") from None


def _command(value: Any) -> float:
    """``value`` as a float if it is a real number (a numpy scalar or one-element array too).

    Raises
    ------
    TypeError
        For anything else (a string, a bool, a list, None, an array of several numbers).
    """
    if isinstance(value, bool | str | bytes) or not isinstance(value, numbers.Real | np.ndarray):
        raise TypeError(type(value).__name__)
    if isinstance(value, np.ndarray):
        if value.size != 1 or value.dtype.kind not in "fiu":
            raise TypeError("array")
        return float(value.reshape(()))
    try:
        return float(value)
    except OverflowError:  # an int beyond the floats: as far off as an infinite one
        return math.inf if value > 0 else -math.inf  # type: ignore[operator]


def _sample_time(obj: Any, label: str) -> float:
    try:
        value = obj.sample_time
    except _USER_ERRORS as exc:  # a property that raises, or calls sys.exit()
        if isinstance(exc, AttributeError):
            raise ScenarioError(
                f"{label}: the controller has no numeric `sample_time` (s)"
            ) from None
        raise ScenarioError(f"{label}: its `sample_time` raised {exc!r}") from None
    try:
        ts = _command(value)
    except TypeError:
        raise ScenarioError(f"{label}: the controller's `sample_time` must be a number (s), "
                            f"got {value!r}") from None
    if not (math.isfinite(ts) and ts > 0):
        raise ScenarioError(f"{label}: `sample_time` must be positive, got {ts}")
    check_sample_time(ts, f"{label}: `sample_time`")
    return ts


class ControllerSource:
    """An opened ``controller`` specification.

    Attributes
    ----------
    spec : str
        As given.
    kind : {"name", "fmu", "file", "factory"}
        What it was.
    """

    def __init__(self, spec: str, kind: str, make: Callable[[float], Controller],
                 close: Callable[[], None] | None = None,
                 fatal: Callable[[], bool] | None = None) -> None:
        self.spec, self.kind = spec, kind
        self._make, self._close = make, close
        self._fatal = fatal

    @property
    def fatal(self) -> bool:
        """True once a controller FMU answered ``fmi2Fatal``: it cannot run again."""
        return self._fatal is not None and self._fatal()

    def controller(self, sample_time: float) -> Controller:
        """The controller for a scenario whose own sample time is ``sample_time`` (s).

        FMU, factory and file controllers that state their sample time keep it.
        """
        return self._make(sample_time)

    def close(self) -> None:
        """Free resources (a controller FMU)."""
        if self._close is not None:
            self._close()
            self._close = None

    def __enter__(self) -> ControllerSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _open_fmu(spec: str, path: Path, names: Mapping[str, str], label: str) -> ControllerSource:
    ctrl = FmuController(path, names=names, what=f"{label} {path}")
    fixed = ctrl._host.step_size is not None

    def make(ts: float) -> Controller:
        if not fixed:
            ctrl.sample_time = float(ts)
        return ctrl

    return ControllerSource(spec, "fmu", make, ctrl.close, lambda: ctrl._host.fatal)


def _open_factory(spec: str, label: str) -> ControllerSource:
    module_name, func_name = spec.split(":")
    added = False
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        sys.path.insert(0, cwd)  # first, as `python -m` does: the user's module wins
        added = True
    try:
        _check_not_shadowed(module_name.split(".")[0], cwd, f"{label} {spec}")
        module = importlib.import_module(module_name)
    except ScenarioError:
        raise
    except _USER_ERRORS as exc:  # ImportError, or whatever the module raises on import
        hint = _py_hint(spec) if isinstance(exc, ModuleNotFoundError) else ""
        raise ScenarioError(
            f"{label} {spec}: cannot import module `{module_name}`: {exc!r}{hint}"
        ) from None
    finally:
        if added:
            sys.path.remove(cwd)
    factory = getattr(module, func_name, None)
    if not callable(factory):
        raise ScenarioError(f"{label} {spec}: module `{module_name}` has no function "
                            f"`{func_name}`")
    try:
        obj = factory()
    except _USER_ERRORS as exc:
        raise ScenarioError(f"{label} {spec}: the factory raised {exc!r}") from None
    missing = [m for m in ("update", "reset") if not callable(_attribute(obj, m))]
    if missing:
        raise ScenarioError(f"{label} {spec}: the factory's object has no "
                            f"{' or '.join(f'`{m}()`' for m in missing)}")
    checked = CheckedController(obj, f"{label} {spec}")
    _try_controller(obj, f"{label} {spec}")
    return ControllerSource(spec, "factory", lambda ts: checked)


def _attribute(obj: Any, name: str) -> Any:
    """``obj.name``, or None if it has none or its property raises."""
    try:
        return getattr(obj, name, None)
    except _USER_ERRORS:
        return None


def _check_not_shadowed(top: str, cwd: str, label: str) -> None:
    """Refuse a module of the current directory whose name a loaded module already has.

    The current directory is searched first, but a module this process has already imported
    (``control`` is python-control, which ebs-surrogate uses) would be returned instead.
    """
    loaded = sys.modules.get(top)
    if loaded is None:
        return
    from importlib.machinery import PathFinder

    own = PathFinder.find_spec(top, [cwd])
    origin = getattr(own, "origin", None)
    if own is None or origin is None:
        return
    if Path(origin).resolve() != Path(str(getattr(loaded, "__file__", "") or "")).resolve():
        raise ScenarioError(f"{label}: module `{top}` in {cwd} has the name of the module "
                            f"`{top}` ebs-surrogate has already loaded "
                            f"({getattr(loaded, '__file__', None) or 'built in'}); rename it")


def _try_controller(obj: Any, label: str) -> None:
    """Refuse a factory's object whose ``update`` cannot take two numbers or returns no number.

    ``reset()`` and one ``update(0.0, 0.0)`` are called (the run resets the controller again).
    An exception there is left to the run, which reports it as a controller failure.

    Raises
    ------
    ScenarioError
        If ``update`` does not take ``(reference, measured)`` or returns something other than
        a real number.
    """
    try:
        inspect.signature(obj.update).bind(0.0, 0.0)
    except TypeError as exc:
        raise ScenarioError(f"{label}: update() must take (reference_bar, measured_bar): "
                            f"{exc}") from None
    except ValueError:  # no signature to inspect (a builtin): the call below tells
        pass
    try:
        obj.reset()
        out = obj.update(0.0, 0.0)
    except _USER_ERRORS:
        return
    try:
        _command(out)
    except TypeError:
        raise ScenarioError(f"{label}: update() returned {out!r}, not a number "
                            "(the plunger command in mm)") from None


def open_controller(spec: str, *, controller_map: str | Mapping[str, str] | None = None,
                    argument: str = "controller") -> ControllerSource:
    """Open the controller named by ``spec`` (see the module docstring).

    Parameters
    ----------
    spec : str
        ``nominal``, ``detuned``, ``PATH.fmu``, ``PATH.toml`` or ``module:function``.
    controller_map : str or mapping, optional
        ``ref=...,measured=...,command=...`` for an FMU (overrides a file's ``[map]``).
    argument : str
        The caller's argument ``spec`` came from, named in messages (``controller x.fmu: ...``)
        and as :attr:`~ebs_surrogate.errors.EbsError.argument`.

    Raises
    ------
    EbsError
        Unknown name, missing file, an FMU without the mapped variables or with units that
        cannot be converted, a bad controller file, a factory that cannot be imported or does
        not return a controller -- with a one-line message.
    """
    defaults = DEFAULT_CONTROLLER_NAMES
    text = str(spec)
    if text.endswith(".fmu"):
        with naming_argument("controller_map"):
            names = parse_map(controller_map, defaults, option="controller_map")
        with naming_argument(argument):
            return _open_fmu(text, Path(text), names, argument)
    if text.endswith(".toml"):
        path = Path(text)
        doc = read_controller_file(path)
        where = f"controller file {path}"
        if "fmu" in doc:
            fmu = Path(doc["fmu"])
            fmu = fmu if fmu.is_absolute() else path.parent / fmu
            names = parse_map(doc.get("map"), defaults, option=f"{where} [map]")
            with naming_argument("controller_map"):
                names = parse_map(controller_map, names, option="controller_map")
            return _open_fmu(text, fmu, names, f"{where}: fmu")
        if controller_map is not None:
            raise ScenarioError("controller_map: only applies to a controller FMU",
                                argument="controller_map")
        # check now
        build_controller(doc, sample_time=SAMPLE_TIME, where=where, default_name=path.stem)
        return ControllerSource(text, "file", lambda ts: build_controller(
            doc, sample_time=ts, where=where, default_name=path.stem))
    if controller_map is not None:
        raise ScenarioError("controller_map: only applies to a controller FMU",
                            argument="controller_map")
    if _FACTORY.match(text):
        with naming_argument(argument):
            return _open_factory(text, argument)
    if text in CONTROLLERS:
        return ControllerSource(text, "name", lambda ts: make_controller(text, sample_time=ts))
    raise ScenarioError(
        f"{argument} {text}: unknown controller; give one of {', '.join(CONTROLLERS)}, a "
        f"CONTROLLER.fmu, a CONTROLLER.toml or module:function{_py_hint(text)}",
        argument=argument
    )


def _py_hint(text: str) -> str:
    """How to name a factory given as its Python file (``my_pid.py:make``, ``my_pid.py``)."""
    path, sep, func = text.rpartition(":") if ":" in text else (text, "", "")
    if not path.endswith(".py"):
        return ""
    file = Path(path)
    module = file.stem
    where = ("" if file.parent == Path(".") else
             f", run from {file.parent} or with it on PYTHONPATH")
    if sep and _FACTORY.match(f"{module}:{func}"):
        return f"; give the module without `.py`{where}: {module}:{func}"
    if not sep and _FACTORY.match(f"{module}:f"):
        return f"; name the factory function, without `.py`{where}: {module}:FUNCTION"
    return ""
    parts = [p for p in Path(path[:-3]).parts if p not in (".", "/")]
    module = ".".join(parts)
    if sep and _FACTORY.match(f"{module}:{func}"):
        return f"; give the module without `.py`: {module}:{func}"
    if not sep and _FACTORY.match(f"{module}:f"):
        return f"; name the factory function, without `.py`: {module}:FUNCTION"
    return ""
