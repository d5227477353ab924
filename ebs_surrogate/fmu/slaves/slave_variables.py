"""The variable table and the ``get``/``set`` accessors of the ebs-surrogate pythonfmu slaves.

Shipped in every FMU's runtime package next to :mod:`.slave_base`, whose
:class:`~.slave_base.GuardedSlave` adds the sample clock, the state machine and the FMU state on
top of :class:`VariableSlave`.

**Accessors.**  Every ``get``/``set`` of Real, Integer, Boolean and String validates each value
reference (exists, has that type, may be set in the current state: inputs in every state
before ``terminate``, parameters only before ``exitInitializationMode``, outputs never).
pythonfmu 0.7 turns any exception into ``fmi2Fatal`` and gives accessors no other failure
status, so an invalid reference is logged as an error and the call returns ``fmi2OK`` with a
defined value (``0.0``, ``0``, ``False``, ``""``) and changes nothing.  A ``set`` is all or
nothing: one invalid reference, or a non-finite value of a parameter, and no value of the call
is set.
"""

from __future__ import annotations

from typing import Any

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Initial, Fmi2Status

INSTANTIATED, INITIALIZING, STEPPING, TERMINATED = "instantiated", "initialization", "step", \
    "terminated"
#: State after a step whose outputs would have been non-finite or runaway (see ``_fail``).
FAILED = "failed"
MODES = {m: m for m in (INSTANTIATED, INITIALIZING, STEPPING, TERMINATED, FAILED)}

_DEFAULTS: dict[type, Any] = {float: 0.0, int: 0, bool: False, str: ""}
_TYPE_NAMES = {float: "Real", int: "Integer", bool: "Boolean", str: "String"}
_VAR_CLASSES: dict[type, Any] = {float: Real, int: Integer, bool: Boolean, str: String}


class VariableSlave(Fmi2Slave):
    """pythonfmu slave base owning the variables: declaration, value table, checked accessors.

    The FMI state (``self._mode``, one of :data:`MODES`) decides what may be set; subclasses
    change it with :meth:`_set_mode`.  :meth:`_on_parameters_set` is called after a ``set*``
    call before ``exitInitializationMode``.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._mode = INSTANTIATED
        self._vals: list[Any] = []  # value by value reference
        self._types: list[type] = []
        self._roles: list[str] = []  # "input", "parameter" or "output"
        self._gettable: dict[type, frozenset[int]] = {t: frozenset() for t in _DEFAULTS}
        self._settable: dict[type, frozenset[int]] = {t: frozenset() for t in _DEFAULTS}
        self._real_inputs_fast: frozenset[int] = frozenset()  # Real inputs while stepping

    def log(self, msg: str, status: Fmi2Status = Fmi2Status.ok, category: str | None = None,
            debug: Any = None) -> None:
        """pythonfmu's ``log`` with every ``%`` doubled.

        The binary passes the message to the host's logger as its printf format, with no
        arguments (FMI 2.0.5, 2.1.5: ``message`` has printf's format control), and loggers
        format it (fmpy's logger proxy, C hosts): a ``%s`` from a value in a message (such as
        the content of a serialized state) read an argument that was never passed and crashed
        the host (fmpy too).  The native runtime doubles them as well.
        """
        del debug  # deprecated in pythonfmu, no effect
        super().log(str(msg).replace("%", "%%"), status, category)

    # -- variables ----------------------------------------------------------------------------

    def _add_variable(
        self, name: str, kind: type, role: str, value: Any, description: str = ""
    ) -> int:
        """Register a variable; ``role`` is "input", "parameter" or "output"; return its vr."""
        vr = len(self.vars)
        self._vals.append(kind(value))
        self._types.append(kind)
        self._roles.append(role)
        getter = lambda: self._vals[vr]  # noqa: E731 - pythonfmu wants a callable
        setter = lambda v: self._vals.__setitem__(vr, kind(v))  # noqa: E731
        cls = _VAR_CLASSES[kind]
        discrete = kind is not float
        if role == "output":
            # calculated, also the Boolean ones: an output with initial="exact" is one a host may
            # set before initialisation (FMI 2.0, 4.2.4; fmpy's start_values do), which the FMU
            # refuses
            var = cls(name, causality=Fmi2Causality.output, getter=getter,
                      variability=Fmi2Variability.discrete if discrete
                      else Fmi2Variability.continuous,
                      initial=Fmi2Initial.calculated, description=description or None)
        elif role == "input":
            var = cls(name, causality=Fmi2Causality.input, getter=getter, setter=setter,
                      variability=Fmi2Variability.discrete if discrete
                      else Fmi2Variability.continuous, description=description or None)
        else:
            var = cls(name, causality=Fmi2Causality.parameter, getter=getter, setter=setter,
                      variability=Fmi2Variability.fixed, initial=Fmi2Initial.exact,
                      description=description or None)
        self.register_variable(var)
        self._gettable[kind] = self._gettable[kind] | {vr}
        self._update_settable()
        return vr

    def _update_settable(self) -> None:
        roles = {
            INSTANTIATED: ("input", "parameter"),
            INITIALIZING: ("input", "parameter"),
            STEPPING: ("input",),
            FAILED: ("input",),
            TERMINATED: (),
        }[self._mode]
        self._settable = {
            kind: frozenset(vr for vr, (t, r) in enumerate(zip(self._types, self._roles,
                                                                strict=True))
                            if t is kind and r in roles)
            for kind in _DEFAULTS
        }
        self._real_inputs_fast = (self._settable[float] if self._mode == STEPPING
                                  else frozenset())

    def _set_mode(self, mode: str) -> None:
        self._mode = mode
        self._update_settable()

    def _get(self, kind: type, vrs: list[int]) -> list[Any]:
        if self._gettable[kind].issuperset(vrs):
            vals = self._vals
            return [vals[vr] for vr in vrs]
        out = []
        for vr in vrs:
            if vr in self._gettable[kind]:
                out.append(self._vals[vr])
            else:
                self._bad_reference("get", kind, vr)
                out.append(_DEFAULTS[kind])
        return out

    def _set(self, kind: type, vrs: list[int], values: list[Any]) -> None:
        if len(vrs) != len(values):
            self.log(f"set{_TYPE_NAMES[kind]}: {len(vrs)} value references but {len(values)} "
                     "values; nothing set", Fmi2Status.error)
            return
        settable = self._settable[kind]
        if not settable.issuperset(vrs):  # all or nothing: one bad reference sets none
            for vr in vrs:
                if vr not in settable:
                    self._bad_reference("set", kind, vr)
            self.log(f"set{_TYPE_NAMES[kind]}: nothing set", Fmi2Status.error)
            return
        new = [kind(v) for v in values]
        if kind is float:
            roles = self._roles
            for vr, v in zip(vrs, new, strict=True):
                if roles[vr] == "parameter" and v - v != 0.0:  # NaN or inf
                    self.log(f"setReal: parameter `{self.vars[vr].name}` = {v!r} is not finite;"
                             " nothing set", Fmi2Status.error)
                    return
        vals = self._vals
        for vr, v in zip(vrs, new, strict=True):
            vals[vr] = v
        if self._mode is INSTANTIATED or self._mode is INITIALIZING:
            self._on_parameters_set()

    def _bad_reference(self, what: str, kind: type, vr: int) -> None:
        ref = vr & 0xFFFFFFFF  # the binary passes value references as signed C ints
        call = f"{what}{_TYPE_NAMES[kind]}"
        if not 0 <= vr < len(self._types):
            reason = "no such value reference"
        elif self._types[vr] is not kind:
            reason = (f"`{self.vars[vr].name}` is a {_TYPE_NAMES[self._types[vr]]}, "
                      f"not a {_TYPE_NAMES[kind]}")
        else:
            role = self._roles[vr]
            reason = (f"`{self.vars[vr].name}` is an {role}" if role in ("input", "output")
                      else f"`{self.vars[vr].name}` is a {role}")
            reason += f" and cannot be set in the {self._mode} state"
        self.log(f"{call}: value reference {ref}: {reason}; ignored", Fmi2Status.error)

    def _get_safe(self, kind: type, vrs: list[int]) -> list[Any]:
        try:
            return self._get(kind, vrs)
        except Exception as exc:  # the binary needs one value per reference, never an exception
            self.log(f"get{_TYPE_NAMES[kind]}: {exc!r}", Fmi2Status.error)
            return [_DEFAULTS[kind]] * len(vrs)

    def get_real(self, vrs: list[int]) -> list[float]:
        if self._gettable[float].issuperset(vrs):  # fast path of every step
            vals = self._vals
            return [vals[vr] for vr in vrs]
        return self._get_safe(float, vrs)

    def get_integer(self, vrs: list[int]) -> list[int]:
        return self._get_safe(int, vrs)

    def get_boolean(self, vrs: list[int]) -> list[bool]:
        if self._gettable[bool].issuperset(vrs):  # fast path of every step (the flag)
            vals = self._vals
            return [vals[vr] for vr in vrs]
        return self._get_safe(bool, vrs)

    def get_string(self, vrs: list[int]) -> list[str]:
        return self._get_safe(str, vrs)

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        try:
            if self._real_inputs_fast.issuperset(vrs) and len(vrs) == len(values):
                vals = self._vals  # fast path of every step: inputs while stepping
                for vr, v in zip(vrs, values):  # noqa: B905 - lengths checked
                    vals[vr] = v
                return
            self._set(float, vrs, values)
        except Exception as exc:  # never raise into the binary (would be fmi2Fatal)
            self.log(f"setReal: {exc!r}", Fmi2Status.error)

    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        self._set_logged("setInteger", int, vrs, values)

    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        self._set_logged("setBoolean", bool, vrs, values)

    def set_string(self, vrs: list[int], values: list[str]) -> None:
        self._set_logged("setString", str, vrs, values)

    def _set_logged(self, call: str, kind: type, vrs: list[int], values: list[Any]) -> None:
        """``_set`` for the FMI call ``call``: an error is logged, never raised."""
        try:
            self._set(kind, vrs, values)
        except Exception as exc:  # never raise into the binary (would be fmi2Fatal)
            self.log(f"{call}: {exc!r}", Fmi2Status.error)

    # -- hooks ----------------------------------------------------------------------------------

    def _on_parameters_set(self) -> None:
        """Called after a ``set*`` call before ``exitInitializationMode``."""
