"""An FMI 2.0 co-simulation FMU as a closed-loop plant (:class:`FmuPlant`).

The FMU is stepped through fmpy's ``FMU2Slave`` (:mod:`ebs_surrogate.fmu.host`); at each sample
:class:`FmuPlant` calls the C functions ``fmi2SetReal``, ``fmi2DoStep`` (once per FMU step in the
sample), ``fmi2GetReal`` and -- while no step of the run has reported it yet --
``fmi2GetBoolean`` of the ``extrapolating`` flag, with arguments allocated once
(:meth:`ebs_surrogate.fmu.calls.RealCalls.bound`).  Every status is checked.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from ..errors import FmuError
from ..fmu.host import CoSimFmu, FmuCallError, Port
from ..signals import unit_of
from ..units import SAMPLE_TIME
from .plants import INPUT, OUTPUTS, PlantStepError

__all__ = ["FmuPlant"]


class FmuPlant:
    """An FMI 2.0 co-simulation FMU as a :class:`~.plants.Plant`, stepped through fmpy.

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file.
    sample_time : float
        Controller sample time (s).  If the FMU states a DefaultExperiment ``stepSize``,
        ``sample_time`` must be a whole multiple of it (the FMU is then stepped that many times
        per sample).
    names : mapping of str to str, optional
        FMU variable of each harness signal (``plunger_cmd``, ``actuator_pressure``,
        ``actuator_volume``); unmapped signals use their own name.  Units declared in the model
        description are converted exactly to mm, bar and cm3 (:mod:`ebs_surrogate.units`).
    what : str, optional
        How the FMU is named in messages (default ``FMU <path>``).

    Attributes
    ----------
    extrapolated : bool
        True once a step since the last :meth:`reset` set the FMU's Boolean output
        ``extrapolating`` (if it has one).

    Raises
    ------
    FmuError
        Unreadable FMU, not FMI 2.0 co-simulation, missing or wrongly declared variables, units
        that cannot be converted (all listed at once), or a step size that cannot work with
        ``sample_time``.

    Notes
    -----
    Use as a context manager or call :meth:`close` to free the instance and the unpacked files.
    The FMU is instantiated once; :meth:`reset` re-initialises it (``fmi2Reset``) for the next run.
    """

    def __init__(self, path: str | Path, *, sample_time: float = SAMPLE_TIME,
                 names: Mapping[str, str] | None = None, what: str | None = None) -> None:
        self.path = Path(path)
        ports = [Port(INPUT, "input", unit_of(INPUT))]
        ports += [Port(name, "output", unit_of(name)) for name in OUTPUTS]
        host = CoSimFmu(path, ports, names or {}, what=what or f"FMU {self.path}",
                        instance_name="plant")
        self._host = host
        try:
            self.sample_time = float(sample_time)
            self.substeps = host.substeps(self.sample_time)
        except FmuError:
            host.close()
            raise
        self.model_description = host.model_description
        self.names = {role: names.get(role, role) if names else role
                      for role in (INPUT, *OUTPUTS)}
        self._fmu: Any = host.fmu
        self._cin = host.conversions[INPUT]
        self._cout = [host.conversions[name] for name in OUTPUTS]
        self._scaled = not all(c.identity for c in (self._cin, *self._cout))
        extra = host.variables.get("extrapolating")
        flags = ["extrapolating"] if extra is not None and extra.type == "Boolean" else []
        self._calls = host.real_calls([INPUT], list(OUTPUTS), flags)
        self._has_flag = bool(flags)
        self.extrapolated = False
        self._step = self._sample_function()

    def __enter__(self) -> FmuPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def fatal(self) -> bool:
        """True once a call answered ``fmi2Fatal`` (the FMU is then never called again)."""
        return self._host.fatal

    def close(self) -> None:
        """Terminate and free the FMU instance and delete the unpacked files."""
        self._fmu = None
        self._host.close()

    def _outputs(self) -> tuple[float, float]:
        calls = self._calls
        y = calls.get_outputs()
        if self._has_flag and calls.get_flags()[0]:
            self.extrapolated = True
        if self._scaled:
            return self._cout[0].forward(y[0]), self._cout[1].forward(y[1])
        return y[0], y[1]

    def reset(self) -> tuple[float, float]:
        """(Re-)initialise the FMU at time 0; outputs after initialisation.

        Raises
        ------
        FmuError
            If the first initialisation fails (the FMU cannot run at all: bad input).
        PlantStepError
            If a re-initialisation after a run fails: that run fails, as when a step fails.
        """
        again = self._host.initialised
        try:
            self._host.initialise()
            self._fmu = self._host.fmu
            self.extrapolated = False
            try:
                y = self._outputs()
            except FmuCallError as exc:
                self._host.note_status(exc.status)
                raise FmuError(f"{self._host.what}: {exc}") from None
        except FmuError as exc:
            if not again:
                raise
            raise PlantStepError(str(exc), status=4 if self._host.fatal else 3) from None
        self._step = self._sample_function()
        return y

    def step(self, plunger_cmd_mm: float) -> tuple[float, float]:
        """Set ``plunger_cmd`` and call ``doStep`` (``substeps`` times); read the outputs.

        Raises
        ------
        PlantStepError
            If an FMI call answers Discard, Error or Fatal (every status is checked).
        """
        return self._step(plunger_cmd_mm)

    @property
    def step_function(self) -> Callable[[float], tuple[float, float]]:
        """:meth:`step` without the method call (for a loop); valid until :meth:`reset`."""
        return self._step

    def _sample_function(self) -> Callable[[float], tuple[float, float]]:
        """One sample from communication point 0, as a closure over prebuilt call arguments.

        The C functions are called directly (:meth:`RealCalls.bound`: a Python method per FMI
        call costs about as much as the native FMU's step) and everything the sample needs is
        a local of the closure.  ``fmi2GetBoolean`` of the flag is skipped once a step of the
        run has set it: :attr:`extrapolated` cannot change any more.
        """
        calls = self._calls
        set_real, do_step, get_real, get_flags = calls.bound()
        u, y, f = calls.u, calls.y, calls.f
        t = calls.t
        substeps = self.substeps
        h = self.sample_time / substeps
        calls.h.value = h
        to_fmu = self._cin.backward
        from_p, from_v = self._cout[0].forward, self._cout[1].forward
        scaled = self._scaled
        read_flag = self._has_flag and not self.extrapolated
        plant = self
        host = self._host

        def failed(function: str, status: int) -> None:
            host.note_status(status)
            _failed(function, status)

        k = 0  # FMU steps done: the next communication point is k * h

        def step(plunger_cmd_mm: float) -> tuple[float, float]:
            nonlocal k, read_flag
            # a c_double item takes any real number as float() would
            u[0] = to_fmu(float(plunger_cmd_mm)) if scaled else plunger_cmd_mm
            st = set_real()
            if st > 1:
                failed("fmi2SetReal", st)
            if substeps == 1:
                t.value = k * h
                st = do_step()
                if st > 1:
                    failed("fmi2DoStep", st)
                k += 1
            else:
                for _ in range(substeps):
                    t.value = k * h
                    st = do_step()
                    if st > 1:
                        failed("fmi2DoStep", st)
                    k += 1
            st = get_real()
            if st > 1:
                failed("fmi2GetReal", st)
            if read_flag:
                st = get_flags()
                if st > 1:
                    failed("fmi2GetBoolean", st)
                if f[0]:
                    plant.extrapolated = True
                    read_flag = False
            if scaled:
                return from_p(y[0]), from_v(y[1])
            return y[0], y[1]

        return step


def _failed(function: str, status: int) -> None:
    """Raise the :class:`PlantStepError` of an FMI call that answered ``status`` (> Warning)."""
    raise PlantStepError(str(FmuCallError(function, status)), status=status)
