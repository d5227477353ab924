"""FMI 2.0 co-simulation contract shared by the ebs-surrogate pythonfmu slaves.

Shipped in every FMU's runtime package next to the concrete slave (``surrogate_slave.py`` or
``physics_slave.py``).  :class:`GuardedSlave` owns everything the FMI status rules are about,
so that the concrete slaves only load their model and advance it by whole samples:

* **Sample clock.**  The model is discrete with sample time ``Ts`` from the start time ``t0``.
  ``doStep(t, h)`` advances over every instant ``t0 + k Ts`` in ``(t, t + h]``.  An instant
  counts as reached when ``(t + h - t0) / Ts`` is within :func:`clock_tolerance` samples of it
  (``1e-6`` plus a term growing with ``k`` and ``|t|`` that covers the drift of a host summing
  ``t += h``, at most ``0.1``), so accumulated and integer-indexed time give the same samples.
  Each sample ``[t_k, t_k+1)`` holds the inputs in force at ``t_k``: those set at the last
  communication point at or before ``t_k``.  A step that ends between two instants latches
  them for the sample under way, so a host stepping finer than ``Ts`` gets the response of a
  sampled plant (an input set between two instants acts from the next one), whatever its step.
* **Refused steps** (``fmi2Discard``, with a message of that status, state unchanged):
  ``doStep`` before ``exitInitializationMode`` or after ``terminate``; non-finite ``t`` or ``h``;
  ``h < 0``; a communication point that does not continue from the end of the last step
  (backwards or forward jumps, beyond the clock tolerance); a step of more than
  :data:`MAX_STEP_SAMPLES` samples; a step past the stop time ``setupExperiment`` defined
  (:func:`past_stop`); non-finite inputs; non-finite or runaway outputs (the model
  state is rolled back to the start of the step, so the instance stays usable).
* **Accessors.**  Every ``get``/``set`` validates each value reference and never raises
  (:mod:`.slave_variables`, the variable table of :class:`GuardedSlave`).
* **FMU state.**  A state carries a format tag and the FMU's identity, and its serialized bytes
  a SHA-256 of the rest; ``setFMUstate`` with a state of another FMU, or with bytes that are
  damaged or do not deserialize, logs an error and restores nothing (``fmi2OK``: pythonfmu has
  no other status for it).
"""

from __future__ import annotations

import hashlib
import json
import math
from typing import Any

from pythonfmu.enums import Fmi2Status

from .exit_release import release_at_exit
from .slave_variables import (
    FAILED,
    INITIALIZING,
    INSTANTIATED,
    MODES,
    STEPPING,
    TERMINATED,
    VariableSlave,
)

#: Largest number of samples one ``doStep`` may advance (longer steps are refused).
MAX_STEP_SAMPLES = 100_000
#: ``format`` tag of a saved FMU state.
STATE_FORMAT = "ebs-fmu-state-2"

_DRIFT = 2.0**-49  # clock drift per addition and sample, with a safety factor 16


def clock_tolerance(k: float, t0_samples: float = 0.0) -> float:
    """Tolerance, in samples, within which a step end counts as reaching sample instant ``k``.

    ``1e-6 + 2**-49 k (k + |t0| / Ts)`` samples, at most ``0.1``.  The second term is the drift of
    a host that sums ``t += h`` from ``t0``: each of the ``k`` additions rounds by up to half an
    ulp of ``t``, about ``(|t0| + k Ts) 2**-53``, with a safety factor 16.
    """
    return min(0.1, 1e-6 + _DRIFT * k * (k + abs(t0_samples)))


def sample_target(t_end: float, t0: float, ts: float) -> int:
    """Number of sample instants ``t0 + k Ts`` (k >= 1) reached at time ``t_end``.

    The nearest instant counts as reached when ``t_end`` is within :func:`clock_tolerance` of it.
    """
    pos = (t_end - t0) / ts
    k = round(pos)
    if abs(pos - k) <= clock_tolerance(k, t0 / ts):
        return int(k)
    return math.floor(pos)


def past_stop(t_end: float, stop: float, tol: float, ts: float) -> bool:
    """Whether a step ending at ``t_end`` computes past the stop time ``stop`` (FMI 2.0.5,
    2.1.6: ``fmi2Error``; a pythonfmu slave can only refuse the step with ``fmi2Discard``).

    Within the clock tolerance (``tol`` samples of ``ts``, at most 0.1) or ``1e-9 |stop|``
    (``math.isclose``'s default, with which hosts such as fmpy decide they have reached the
    stop time) the step ends *at* the stop time.
    """
    return t_end - stop > max(min(tol, 0.1) * ts, 1e-9 * abs(stop))


class GuardedSlave(VariableSlave):
    """pythonfmu slave base enforcing the FMI 2.0 call rules (see the module docstring).

    Subclasses call :meth:`_add_variable` to declare variables, set ``self._ts``, and implement
    :meth:`_advance`, :meth:`_payload`, :meth:`_load_payload` and (optionally)
    :meth:`_on_initialized` and :meth:`_on_parameters_set`.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        try:  # pythonfmu 0.7.0's double release at exit (see exit_release)
            release_at_exit(kwargs.get("resources"))
        except Exception as exc:
            self.log(f"could not register the interpreter-state release at exit: {exc!r}",
                     Fmi2Status.warning)
        self._ts = 1.0
        self._t0 = 0.0
        self._t_end = 0.0
        self._stop = math.inf  # the stop time setupExperiment defined (steps may not pass it)
        self._k = 0  # sample instants advanced since t0
        self._in_vrs: list[int] = []  # value references of the inputs (set by the subclass)
        # The inputs of the sample under way, when it began before the last step ended
        # (a step ended between two sample instants); None at a sample instant.
        self._held: list[float] | None = None
        self._identity = ""
        self._failure = ""  # why the instance is FAILED

    # -- state machine ------------------------------------------------------------------------

    def _wrong_state(self, call: str) -> None:
        self.log(f"{call} is not allowed in the {self._mode} state; ignored", Fmi2Status.error)

    def setup_experiment(self, start_time: float, stop_time: Any = None, *args: Any) -> None:
        try:
            if self._mode != INSTANTIATED:
                self._wrong_state("setupExperiment")
                return
            t0 = float(start_time)
            if not math.isfinite(t0):
                self.log(f"setupExperiment: start time {t0} is not finite; ignored",
                         Fmi2Status.error)
                return
            if stop_time is not None and not float(stop_time) >= t0:
                self.log(f"setupExperiment: stop time {float(stop_time)!r} before start time "
                         f"{t0!r}; ignored", Fmi2Status.error)
                return
            self._t0 = self._t_end = t0
            self._stop = math.inf if stop_time is None else float(stop_time)
        except Exception as exc:
            self.log(f"setupExperiment: {exc!r}", Fmi2Status.error)

    def enter_initialization_mode(self) -> None:
        if self._mode != INSTANTIATED:
            self._wrong_state("enterInitializationMode")
            return
        self._set_mode(INITIALIZING)

    def exit_initialization_mode(self) -> None:
        if self._mode != INITIALIZING:
            self._wrong_state("exitInitializationMode")
            return
        try:
            self._on_initialized()
        except Exception as exc:
            self.log(f"exitInitializationMode: {exc!r}", Fmi2Status.error)
        self._set_mode(STEPPING)

    def terminate(self) -> None:
        if self._mode is not STEPPING and self._mode is not FAILED:
            self._wrong_state("terminate")
            return
        self._set_mode(TERMINATED)

    def _refuse(self, t: float, h: float, why: str) -> bool:
        # The binary answers False with fmi2Discard: the message carries the same status.
        self.log(f"doStep(t={t!r}, h={h!r}) refused: {why}", Fmi2Status.discard)
        return False

    def do_step(self, current_time: float, step_size: float) -> bool:
        t, h = current_time, step_size
        try:
            t_end = t + h
            # One comparison chain for the common case: stepping, finite, h >= 0.
            if self._mode is not STEPPING or not h >= 0.0 or t_end - t_end != 0.0:
                return self._refuse_bad_call(t, h)
            ts, k_now, t0 = self._ts, self._k, self._t0
            t0s = abs(t0) / ts
            # clock_tolerance and sample_target, inlined (this runs once per step).
            tol = 1e-6 + _DRIFT * k_now * (k_now + t0s)
            if abs(t - self._t_end) > (tol if tol < 0.1 else 0.1) * ts:
                return self._refuse(
                    t, h, f"the communication point does not continue from the end of the "
                    f"last step (t={self._t_end!r})")
            if t_end > self._stop and past_stop(t_end, self._stop, tol, ts):
                return self._refuse(t, h, f"t + h = {t_end!r} is past the stop time "
                                    f"{self._stop!r} that fmi2SetupExperiment defined")
            pos = (t_end - t0) / ts
            target = round(pos)
            tol = 1e-6 + _DRIFT * target * (target + t0s)
            on_sample = abs(pos - target) <= (tol if tol < 0.1 else 0.1)
            if not on_sample:
                target = math.floor(pos)
            n = target - k_now
            held = self._held
            if not on_sample and (n > 0 or held is None):
                # the present inputs will hold over the sample under way: refuse them now if
                # they are not finite (latched, they would refuse every later step)
                for vr in self._in_vrs:
                    if self._vals[vr] - self._vals[vr] != 0.0:
                        return self._check_finite(t, [self.vars[v].name for v in self._in_vrs],
                                                  self._in_vrs, "input")
            if n > 0:
                if n > MAX_STEP_SAMPLES:
                    return self._refuse(t, h, f"{n} samples in one step (at most "
                                        f"{MAX_STEP_SAMPLES}); use shorter communication steps")
                if held is not None and not all(math.isfinite(v) for v in held):
                    return self._latched_not_finite(t, held)
                if not self._advance(n, t, held):
                    return False
                self._k = target
                # the sample under way began inside this step: the present inputs hold over it
                self._held = None if on_sample else [self._vals[vr] for vr in self._in_vrs]
            elif held is None and not on_sample:
                # a step from a sample instant that ends before the next one
                self._held = [self._vals[vr] for vr in self._in_vrs]
            self._t_end = t_end
            return True
        except Exception as exc:  # never raise into the binary (would be fmi2Fatal)
            self.log(f"doStep(t={t!r}, h={h!r}): {exc!r}", Fmi2Status.discard)
            return False

    def _refuse_bad_call(self, t: float, h: float) -> bool:
        if self._mode is FAILED:
            return self._refuse(t, h, f"{self._failure}; the instance needs fmi2Reset or "
                                "fmi2SetFMUstate with an earlier state")
        if self._mode is not STEPPING:
            return self._refuse(t, h, f"not allowed in the {self._mode} state")
        if not (math.isfinite(t) and math.isfinite(h)):
            return self._refuse(t, h, "the time and step size must be finite")
        if h < 0.0:
            return self._refuse(t, h, "negative step size")
        return self._refuse(t, h, "t + h is not finite")

    def _latched_not_finite(self, t: float, held: list[float]) -> bool:
        """Log (discard) the first latched input that is not finite; False."""
        name, v = next((self.vars[vr].name, v) for vr, v in zip(self._in_vrs, held, strict=True)
                       if not math.isfinite(v))
        self.log(f"input `{name}` was {v} when the sample under way began; step at t={t!r} "
                 "discarded, outputs unchanged", Fmi2Status.discard)
        return False

    def _fail(self, t: float, why: str) -> bool:
        """Mark the instance FAILED (doStep refused until reset or restore); log; False."""
        self._failure = why
        self.log(f"doStep at t={t!r}: {why}; step discarded, outputs unchanged; the instance "
                 "needs fmi2Reset or fmi2SetFMUstate with an earlier state", Fmi2Status.discard)
        self._set_mode(FAILED)
        return False

    def _check_finite(self, t: float, names: list[str], vrs: list[int], what: str) -> bool:
        """Log and return False if a value of ``vrs`` is not finite."""
        vals = self._vals
        for name, vr in zip(names, vrs, strict=True):
            v = vals[vr]
            if not math.isfinite(v):
                self.log(f"{what} `{name}` is {v} at t={t!r}; step discarded, outputs "
                         "unchanged", Fmi2Status.discard)
                return False
        return True

    # -- hooks ----------------------------------------------------------------------------------

    def _advance(self, n: int, t: float, first: list[float] | None) -> bool:
        """Advance ``n >= 1`` samples; log and return False to discard (state unchanged).

        Each sample holds the inputs in force at its first instant: ``first`` (the values of
        :attr:`_in_vrs` latched there, finite: checked before the call) for the first sample
        when it is given, the present inputs otherwise.
        """
        raise NotImplementedError

    def _on_initialized(self) -> None:
        """Called by ``exitInitializationMode``."""

    def _payload(self) -> dict[str, Any]:
        """Model state of the subclass (JSON-serialisable plain values)."""
        raise NotImplementedError

    def _load_payload(self, payload: dict[str, Any]) -> None:
        """Validate (raise ValueError) and restore a :meth:`_payload`, all or nothing."""
        raise NotImplementedError

    # -- FMU state (plain JSON-serialisable values) ----------------------------------------------

    def _get_fmu_state(self) -> dict[str, Any]:
        try:
            return {
                "format": STATE_FORMAT,
                "fmu": self._identity,
                "mode": self._mode,
                "k": self._k,
                "t0": self._t0,
                "t_end": self._t_end,
                "held": self._held,
                "values": list(self._vals),
                "model": self._payload(),
            }
        except Exception as exc:
            self.log(f"getFMUstate: {exc!r}", Fmi2Status.error)
            return {"format": "invalid", "reason": f"getFMUstate failed: {exc!r}"}

    def _set_fmu_state(self, state: Any) -> None:
        try:
            self._restore(state)
        except Exception as exc:
            self.log(f"setFMUstate: {exc}; state not restored", Fmi2Status.error)

    def _restore(self, state: Any) -> None:
        if not isinstance(state, dict):
            raise ValueError(f"not an FMU state of this FMU (a {type(state).__name__})")
        if state.get("format") != STATE_FORMAT:
            raise ValueError(str(state.get("reason") or "not an FMU state of this FMU"))
        if state.get("fmu") != self._identity:
            raise ValueError(f"the state belongs to another FMU ({state.get('fmu')!r})")
        values = state["values"]
        if not isinstance(values, list) or len(values) != len(self._vals):
            raise ValueError("the state has the wrong number of values")
        vals = [kind(v) for kind, v in zip(self._types, values, strict=True)]
        for vr, (kind, role, v) in enumerate(zip(self._types, self._roles, vals, strict=True)):
            if kind is float and role != "input" and not math.isfinite(v):
                raise ValueError(f"the state's `{self.vars[vr].name}` is {v!r}")
        mode = MODES.get(state["mode"])
        if mode is None or mode is FAILED:
            raise ValueError(f"the state has an unusable mode {state['mode']!r}")
        k, t0, t_end = int(state["k"]), float(state["t0"]), float(state["t_end"])
        if k < 0 or not (math.isfinite(t0) and math.isfinite(t_end)):
            raise ValueError(f"the state's clock is unusable (k={k}, t0={t0!r}, "
                             f"t_end={t_end!r})")
        held = state["held"]
        if held is not None:
            if not isinstance(held, list) or len(held) != len(self._in_vrs):
                raise ValueError("the state's held inputs are unusable")
            held = [float(v) for v in held]
        self._load_payload(state["model"])
        self._vals[:] = vals
        self._k, self._t0, self._t_end, self._held = k, t0, t_end, held
        self._set_mode(mode)

    @staticmethod
    def _fmu_state_to_bytes(state: Any) -> bytes:
        """The SHA-256 of the JSON (64 hex digits), a newline, the JSON of the state."""
        try:
            payload = json.dumps(state, separators=(",", ":")).encode("utf-8")
        except Exception as exc:
            payload = json.dumps({"format": "invalid", "reason": repr(exc)}).encode("utf-8")
        return hashlib.sha256(payload).hexdigest().encode("ascii") + b"\n" + payload

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> Any:
        raw = bytes(state)
        digest, newline, payload = raw.partition(b"\n")
        if not newline or hashlib.sha256(payload).hexdigest().encode("ascii") != digest:
            return {"format": "invalid", "reason": "the serialized state is damaged or not an "
                    "FMU state (its SHA-256 does not match)"}
        try:
            doc = json.loads(payload.decode("utf-8"))
        except Exception as exc:
            return {"format": "invalid",
                    "reason": f"the serialized state does not deserialize ({exc})"}
        if not isinstance(doc, dict):
            return {"format": "invalid", "reason": "the serialized state is not an FMU state"}
        return doc


_ENTRY_CLASSES: dict[int, type] = {}
_KEPT_GLOBALS: list[Any] = []
_SLAVE_CLASSES = (("surrogate_slave", "SurrogateSlave"), ("physics_slave", "PhysicsSlave"))


def entry_class(entry_globals: dict[str, Any], kind: int) -> type:
    """The slave class of an FMU's entry script (kind 0: surrogate, 1: physics), made once.

    pythonfmu 0.7's binary compiles and runs the entry script on every ``fmi2Instantiate``,
    keeps the code and the class it finds alive, and releases one reference to the script's
    globals that it never took.  So the entry script is two lines, the class is created once
    per process and cached here, and every call keeps one reference to the globals (8 bytes)
    to balance the one the binary releases.  That leaves about 1.5 kB per instantiate instead
    of 6-7 kB for a script defining its own class.
    """
    _KEPT_GLOBALS.append(entry_globals)
    cls = _ENTRY_CLASSES.get(kind)
    if cls is None:
        import importlib

        module, name = _SLAVE_CLASSES[kind]
        base = getattr(importlib.import_module(f"{__package__}.{module}"), name)
        cls = type(f"Ebs{name}", (base,), {"__module__": entry_globals.get("__name__")})
        _ENTRY_CLASSES[kind] = cls
    return cls
