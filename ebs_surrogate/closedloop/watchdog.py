"""Wall-clock limits of the closed-loop commands (``--timeout``): one watchdog thread, armed per
run.

The controller and the plant run in this process, in the main thread, through fmpy (an FMU) or
as Python objects.  A call that never returns (``fmi2DoStep`` of a deadlocked FMU, an endless
loop in C or in a Python controller) cannot be broken off from outside, and the instance may
never be called again.  :func:`time_limit` therefore runs a block with a deadline kept by a
second thread: if the block has not ended by then, the thread looks at the main thread's stack
to say which FMU (or Python controller) it was in, and in which call (:class:`Stuck`), calls
the command's ``expired`` function -- it writes the reports of what completed and of this run
as failed, and returns the exit code -- and ends the process with that code (``os._exit``),
the main thread still inside the call.  Nothing is measured or checked per sample: a run that
ends in time costs arming and disarming the one watchdog thread of the process (a lock).

The limit of a run (:class:`TimeLimit`) is by default :data:`ALLOWANCE` seconds plus
:data:`PER_SIMULATED_SECOND` times the scenario's simulated duration: far above any honest run
(the physics plant FMU, the slowest plant shipped, runs the 10 s ``hold_50bar`` in about 1 s,
its limit is 160 s), and a hung FMU in a 1 s scenario is reported after 70 s.  Opening the
plant and the controller (:func:`opening`) has :data:`ALLOWANCE` seconds.

A second process per FMU would survive a hang too, but costs a round trip between processes
per sample: 24 us through a ``multiprocessing`` pipe on the 2-core machine where the native
surrogate's whole sample takes 3.2 us (310x real time would become about 35x).
"""

from __future__ import annotations

import contextlib
import linecache
import math
import os
import shutil
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from types import FrameType
from typing import Any

from ..errors import FmuError
from ..numtext import parse_float

__all__ = ["ALLOWANCE", "PER_SIMULATED_SECOND", "TimeLimit", "DEFAULT_LIMIT", "Stuck",
           "time_limit", "opening", "parse_timeout", "report_error"]

#: Seconds every run may take on top of :data:`PER_SIMULATED_SECOND` (instantiation, the first
#: initialisation, a slow start of a Python FMU).
ALLOWANCE = 60.0
#: Seconds of wall time allowed per second of the scenario (10: a plant ten times slower than
#: real time still passes).
PER_SIMULATED_SECOND = 10.0


@dataclass(frozen=True)
class TimeLimit:
    """The wall-clock limit of one run: ``allowance + per_second * duration`` seconds.

    Attributes
    ----------
    allowance : float
        Seconds, whatever the scenario's length.
    per_second : float
        Seconds per second of simulated time (0: a fixed limit).
    """

    allowance: float = ALLOWANCE
    per_second: float = PER_SIMULATED_SECOND

    def seconds(self, duration: float) -> float:
        """The limit of a run of ``duration`` simulated seconds."""
        return self.allowance + self.per_second * max(float(duration), 0.0)

    @property
    def option(self) -> str:
        """How the limit is named in messages (``--timeout 5`` or the default rule)."""
        if self.per_second == 0:
            return f"--timeout {self.allowance:g}"
        return (f"the default limit of {self.allowance:g} s + {self.per_second:g} x the "
                "scenario's duration")


#: The limit of the command line when ``--timeout`` is not given.
DEFAULT_LIMIT = TimeLimit()


def parse_timeout(text: str) -> TimeLimit | None:
    """``--timeout SECONDS``: a fixed limit per run; ``0`` switches the limit off (None).

    Raises
    ------
    ValueError
        For text, a negative number, nan or infinity (the message says what is expected).
    """
    value = parse_float(text, "a number of seconds (0: no limit)")
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"expected a number of seconds >= 0 (0: no limit), got {text!r}")
    return None if value == 0 else TimeLimit(value, 0.0)


@dataclass
class Stuck:
    """Where the main thread was when a run's limit ran out.

    Attributes
    ----------
    who : str or None
        The FMU or controller, as its messages name it (``plant x.fmu``, ``controller c.fmu``,
        ``controller mod:make``); None if the stack names neither.
    call : str or None
        The FMI function (``fmi2DoStep``) or the controller's method (``update()``).
    at : float or None
        Simulated time of the sample (s), once the run's loop had started.
    first : bool
        In the FMU's instantiation or first initialisation: it cannot run at all (bad input).
    seconds : float
        The limit that ran out.
    samples : tuple or None
        What the run had recorded up to the stuck call, once its loop had started: ``(time,
        reference, (command, pressure, volume, measured))`` as
        :func:`~.loop_result.assemble_result` takes them, copied (the command of the stuck
        sample is nan when the controller did not return it).
    """

    who: str | None = None
    call: str | None = None
    at: float | None = None
    first: bool = False
    seconds: float = 0.0
    samples: tuple[Any, Any, tuple[list[float], list[float], list[float], list[float]]] | None \
        = None

    def message(self, limit: TimeLimit, duration: float | None = None,
                who: str | None = None) -> str:
        """One line: ``who`` (default :attr:`who`) did not return from which call, when (of
        ``duration`` s simulated), and after how long."""
        who = who or self.who or "the run"
        what = f"did not return from {self.call}" if self.call else "did not finish"
        when = ""
        if self.at is not None:
            of = f" of {duration:g} s" if duration is not None else ""
            when = f" at t = {self.at:.3f} s{of}"
        elif self.first and self.call != "fmi2Instantiate":
            when = (" (its first initialisation)" if (self.call or "").startswith("fmi2")
                    else " while it was opened")
        return f"{who} {what}{when} within {self.seconds:.3g} s ({limit.option})"

    def refuse_first(self, limit: TimeLimit, duration: float | None = None) -> None:
        """Raise the error of an FMU stuck in its instantiation or first initialisation.

        Raises
        ------
        FmuError
            If :attr:`first`: the FMU cannot run at all, bad input (exit 2), as when it
            refuses its first initialisation; naming the argument :attr:`who` starts with.
        """
        if self.first:
            raise FmuError(self.message(limit, duration),
                           argument=(self.who or "").split(" ")[0] or None)


#: FMI function of each :class:`~ebs_surrogate.fmu.calls.RealCalls` method and of each call in
#: the sample closure of :class:`~.fmu_plant.FmuPlant`.
_CALLS = {"set_inputs": "fmi2SetReal", "do_step": "fmi2DoStep", "get_outputs": "fmi2GetReal",
          "get_flags": "fmi2GetBoolean", "set_real": "fmi2SetReal", "get_real": "fmi2GetReal"}
#: The package folder as the code objects of its modules spell it (not resolved: through a
#: link it is the link's path).
_PACKAGE = os.path.dirname(os.path.dirname(__file__))


def _ours(frame: FrameType, module: str) -> bool:
    """Whether ``frame`` runs code of ``ebs_surrogate/<module>``."""
    return frame.f_code.co_filename == os.path.join(_PACKAGE, module)


def _host(local: dict[str, Any]) -> Any:
    """The :class:`~ebs_surrogate.fmu.host.CoSimFmu` a frame works on, or None."""
    from ..fmu.host import CoSimFmu

    for name in ("self", "host", "plant"):
        obj = local.get(name)
        if isinstance(obj, CoSimFmu):
            return obj
        inner = getattr(obj, "_host", None) if obj is not None else None
        if isinstance(inner, CoSimFmu):
            return inner
    return None


def stuck_in(ident: int) -> Stuck:
    """What thread ``ident`` is doing, read from its stack (see :class:`Stuck`)."""
    frame = sys._current_frames().get(ident)
    frames: list[FrameType] = []  # innermost first
    while frame is not None:
        frames.append(frame)
        frame = frame.f_back
    out = Stuck()
    for i, f in enumerate(frames):
        code = f.f_code
        local = f.f_locals
        if out.call is None:
            if code.co_name == "_call" and "fmpy" in code.co_filename:
                out.call = str(local.get("fname")) if local.get("fname") else None
            elif _ours(f, "fmu/calls.py") and code.co_name in _CALLS:
                out.call = _CALLS[code.co_name]
            elif code.co_name == "instantiate_slave":
                out.call = "fmi2Instantiate"
        if out.who is None:
            host = _host(local)
            if host is not None:
                out.who = host.what
                if out.call is None and _ours(f, "closedloop/fmu_plant.py"):
                    line = linecache.getline(code.co_filename, f.f_lineno)
                    out.call = next((c for n, c in _CALLS.items() if f"{n}()" in line), None)
                out.first = not getattr(host, "initialised", False) and any(
                    g.f_code.co_name in ("initialise", "__init__") and _host(g.f_locals) is host
                    for g in frames[:i + 1])
            elif _ours(f, "closedloop/controller_io.py") and code.co_name in (
                    "update", "reset", "_try_controller", "_open_factory"):
                label = local.get("label") or getattr(local.get("self"), "_label", None)
                if label and code.co_name == "_open_factory":
                    label = f"{label} {local.get('spec')}"
                if label:
                    out.who = str(label)
                    user = frames[i - 1].f_code.co_name if i > 0 else None
                    out.call = f"{user}()" if user else out.call
                    out.first = code.co_name in ("_try_controller", "_open_factory")
        if _ours(f, "closedloop/harness.py") and code.co_name == "run_closed_loop":
            k, t = local.get("k"), local.get("time")
            if isinstance(k, int) and t is not None and 0 <= k < len(t):
                out.at = float(t[k])
                out.samples = _recorded(local)
            break
    return out


def _recorded(local: dict[str, Any]) -> Any:
    """Copies of the samples :func:`~.harness.run_closed_loop` had recorded (its locals), or
    None if they are not all there.  The main thread is inside a call that does not return,
    so the lists do not change while they are copied."""
    try:
        hist, delay = local["hist"], int(local["delay"])
        cmd, vol, meas = list(local["cmd"]), list(local["v_out"]), list(local["meas"])
        pressure = list(hist[delay:])
        cmd += [math.nan] * (len(pressure) - len(cmd))  # stuck in the controller's update
        if not len(pressure) == len(vol) == len(meas) == len(cmd):
            return None
        return local["time"], local["ref"], (cmd, pressure, vol, meas)
    except (KeyError, TypeError, ValueError):
        return None


def _print_error(exc: BaseException) -> int:
    print(f"error: {exc}", file=sys.stderr)
    return 2


#: How an error raised by a command's ``expired`` function is reported; returns the exit code
#: (the command line sets its own: ``ebs-surrogate test: error: ...``, exit 2).
report_error: list[Callable[[BaseException], int]] = [_print_error]


def _end(code: int) -> None:
    """Flush the output, remove the temporary folders and end the process with ``code``."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    from ..fileio import TEMPORARY_DIRS

    for path in list(TEMPORARY_DIRS):
        shutil.rmtree(path, ignore_errors=True)
    os._exit(code)


def opening(limit: TimeLimit | None) -> contextlib.AbstractContextManager[None]:
    """:func:`time_limit` of opening the plant and the controller (instantiating an FMU,
    importing and trying a Python controller): ``limit.allowance`` seconds; an FMU or
    controller that does not open in that time is bad input (exit 2)."""
    if limit is None:
        return contextlib.nullcontext()

    def refuse(stuck: Stuck) -> int:
        stuck.first = True
        stuck.refuse_first(limit)
        return 2  # not reached

    return time_limit(limit.allowance, refuse)


@dataclass
class _Limit:
    """The limit the watchdog keeps: until when, on which thread, what to call."""

    deadline: float
    seconds: float
    ident: int
    expired: Callable[[Stuck], int]


class _Watchdog:
    """One thread for the process, armed by :func:`time_limit`: arming and disarming take a
    lock (a thread started per run cost about 0.5 ms, a sixth of a 1 s grid cell of the native
    surrogate)."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.limit: _Limit | None = None
        self.fired = False
        self.thread: threading.Thread | None = None

    def arm(self, limit: _Limit) -> None:
        with self.cond:
            if self.thread is None:
                self.thread = threading.Thread(target=self._watch, name="ebs-surrogate-timeout",
                                               daemon=True)
                self.thread.start()
            self.limit = limit
            self.cond.notify()

    def disarm(self) -> bool:
        """Take the limit off; True if it had run out (the watchdog has the process)."""
        with self.cond:
            self.limit = None
            return self.fired

    def _watch(self) -> None:
        with self.cond:
            while True:
                limit = self.limit
                left = math.inf if limit is None else limit.deadline - time.monotonic()
                if left <= 0:
                    break
                self.cond.wait(None if limit is None else min(left, 3600.0))  # 1e300 s too
            self.fired = True
        assert limit is not None
        code = 2
        try:
            stuck = stuck_in(limit.ident)
            stuck.seconds = limit.seconds
            code = limit.expired(stuck)
        except BaseException as exc:  # noqa: BLE001 - reported; the process ends either way
            code = report_error[0](exc)
        finally:
            _end(code)


_WATCHDOG = _Watchdog()


@contextlib.contextmanager
def time_limit(seconds: float | None, expired: Callable[[Stuck], int] | None
               ) -> Iterator[None]:
    """Run the block with a wall-clock limit of ``seconds`` (None, or no ``expired``: none).

    If the block has not ended in time, ``expired`` is called in the watchdog thread with
    where the calling thread is stuck; it writes what is to be written and returns the exit
    code, and the process ends with it (an exception from it is reported as an error, exit 2,
    see :data:`report_error`).  The calling thread, should its call return meanwhile, waits
    at the end of the block for the process to end.  Limits do not nest: one at a time.
    """
    if seconds is None or expired is None:
        yield
        return
    _WATCHDOG.arm(_Limit(time.monotonic() + seconds, seconds, threading.get_ident(), expired))
    try:
        yield
    finally:
        if _WATCHDOG.disarm():  # the watchdog writes the reports and ends the process
            while True:
                with contextlib.suppress(BaseException):
                    time.sleep(60)
