"""Boost (pressure-loop) controllers under test, built and discretised with python-control.

Structure of :class:`BoostController` (one sample every ``sample_time`` = 1 ms)::

    r ─▶ rate limit ─▶ prefilter ─▶ r_f ─▶ x_ff(r_f) = V_total(r_f)/A_p ───────┐ (mm)
                                       └─(+)─▶ e = r_f - p ─▶ PI(z) (c2d) ─(+)─▶ clamp 0..40 mm
                          p (measured, bar) ─(−)┘                              ─▶ plunger_cmd

The gains come from :func:`~.control_design.design_pi` (see :mod:`.control_design`).

Reference path (2-DOF): the demand is rate limited (3000 bar/s) and then shaped by a critically
damped prefilter ``1/(τ s + 1)²`` with τ = 10 ms (discretised with ``c2d``, ZOH).  Feed-forward and
PI both use the shaped reference, so the PI error stays small during transients.  Without the
prefilter a demand step makes the speed-saturated servo overshoot (≈ 10 % at 100 bar, ≈ 75 % on a
20 → 30 bar step); with it the physics plant shows 0.6 % and 3.0 %.  The price is a lag of about
2τ on fast ramps (≈ 8 bar rms on the 4 Hz ABS triangle).

The PI is discretised with ``control.c2d(..., sample_time, method="tustin")``;
:meth:`BoostController.update` runs its ``A, B, C, D`` matrices.  Anti-windup is conditional
integration: while the command is clamped, a state update that would drive it further into the
clamp is skipped; and the state is frozen while ``|e|`` exceeds a 10 bar window (the actuator's
speed limit is a saturation the clamp cannot see).

:func:`detuned_controller` is the deliberately bad variant for regression tests: PI gains ×0.3 and
no feed-forward (and no integration window, which would stall it without feed-forward).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import control
import numpy as np

from ..errors import ScenarioError
from ..units import SAMPLE_TIME
from .control_design import Feedforward, NominalHydraulics, PIDesign, design_pi

__all__ = [
    "BoostController",
    "nominal_controller",
    "detuned_controller",
    "make_controller",
    "CONTROLLERS",
]

#: Names accepted by :func:`make_controller`.
CONTROLLERS: tuple[str, ...] = ("nominal", "detuned")


@dataclass
class BoostController:
    """Discrete PI(+D) pressure controller with feed-forward, rate limit, clamp and anti-windup.

    Parameters
    ----------
    design : PIDesign
        Continuous gains.
    sample_time : float
        Sample time (s); the controller is ``control.c2d(design, sample_time, "tustin")``.
    feedforward : bool
        Add the nominal plunger position ``V_total(r)/A_p`` of the (rate-limited) reference.
    rate_limit : float
        Reference rate limit (bar/s); ``inf`` disables it.
    u_min, u_max : float
        Command clamp (mm): the plunger stroke.
    integration_window : float
        Conditional integration: the state is only updated while ``|e|`` is at most this many
        bar (``inf`` disables the window).  During a large transient the actuator is speed
        limited, which the command clamp does not see; without the window the integrator winds
        up there and the pressure overshoots.
    command_rate_limit : float
        Slew limit of the command (mm/s); ``inf`` disables it.  It counts as a saturation for
        the anti-windup.
    hydraulics : Feedforward
        The feed-forward map (default: the nominal P–V curve, :class:`NominalHydraulics`).
    name : str
        Label used in reports.
    """

    design: PIDesign
    sample_time: float = SAMPLE_TIME
    feedforward: bool = True
    rate_limit: float = 3000.0
    u_min: float = 0.0
    u_max: float = 40.0
    integration_window: float = 10.0
    command_rate_limit: float = math.inf
    prefilter_tau: float = 0.010
    hydraulics: Feedforward = field(default_factory=NominalHydraulics)
    name: str = "boost"

    def __post_init__(self) -> None:
        if not self.sample_time > 0:
            raise ValueError(f"`sample_time` must be positive, got {self.sample_time}")
        if not self.u_max > self.u_min:
            raise ValueError(f"`u_max` ({self.u_max}) must exceed `u_min` ({self.u_min})")
        if not self.rate_limit > 0:
            raise ValueError(f"`rate_limit` must be positive, got {self.rate_limit}")
        if self.prefilter_tau < 0:
            raise ValueError(f"`prefilter_tau` must be >= 0, got {self.prefilter_tau}")
        if self.prefilter_tau > 0:
            pre = control.tf([1.0], [self.prefilter_tau**2, 2 * self.prefilter_tau, 1.0])
            fd = control.c2d(control.ss(pre), self.sample_time, method="zoh")
            self._fa = np.asarray(fd.A, dtype=float)
            self._fb = np.asarray(fd.B, dtype=float)[:, 0]
            self._fc = np.asarray(fd.C, dtype=float)[0, :]
            self._fd = float(np.asarray(fd.D, dtype=float)[0, 0])
            self._f_dc = np.linalg.solve(np.eye(self._fa.shape[0]) - self._fa, self._fb)
        sysd = control.c2d(control.ss(self.design.transfer_function()), self.sample_time,
                          method="tustin")
        self._a = np.asarray(sysd.A, dtype=float)
        self._b = np.asarray(sysd.B, dtype=float)[:, 0]
        self._c = np.asarray(sysd.C, dtype=float)[0, :]
        self._d = float(np.asarray(sysd.D, dtype=float)[0, 0])
        self.reset()

    @property
    def state(self) -> np.ndarray:
        """Copy of the discrete controller state (the integrator)."""
        return self._x.copy()

    def reset(self) -> None:
        """Zero the controller state; the reference path restarts from the next measurement."""
        self._x = np.zeros(self._a.shape[0])
        self._r: float | None = None
        self._u: float | None = None
        self._xf: np.ndarray | None = None

    def update(self, reference_bar: float, measured_bar: float) -> float:
        """One controller sample: return the plunger command (mm) for the coming interval.

        Parameters
        ----------
        reference_bar : float
            Pressure demand (bar).
        measured_bar : float
            Measured system pressure (bar).
        """
        r = float(reference_bar)
        if self._r is None:  # start the reference path from where the plant is
            self._r = float(measured_bar)
            self._xf = self._f_dc * self._r if self.prefilter_tau > 0 else None
        if not math.isfinite(self.rate_limit):
            r_l = r
        else:
            step = self.rate_limit * self.sample_time
            r_l = self._r + min(max(r - self._r, -step), step)
        self._r = r_l
        if self.prefilter_tau > 0:
            if self._xf is None:
                self._xf = self._f_dc * r_l
            r_l, self._xf = (
                float(self._fc @ self._xf) + self._fd * r_l,
                self._fa @ self._xf + self._fb * r_l,
            )
        e = r_l - float(measured_bar)
        u_ff = self.hydraulics.plunger_position(r_l) if self.feedforward else 0.0
        x = self._x
        u = u_ff + float(self._c @ x) + self._d * e
        hi, lo = self.u_max, self.u_min
        if self._u is not None and math.isfinite(self.command_rate_limit):
            du = self.command_rate_limit * self.sample_time
            hi, lo = min(hi, self._u + du), max(lo, self._u - du)
        x_next = self._a @ x + self._b * e
        delta = float(self._c @ (x_next - x))
        if abs(e) > self.integration_window:
            x_next = x
        if u > hi:
            u = hi
            if delta > 0:
                x_next = x
        elif u < lo:
            u = lo
            if delta < 0:
                x_next = x
        self._x = x_next
        self._u = u
        return u


def nominal_controller(sample_time: float = SAMPLE_TIME) -> BoostController:
    """The controller under test: PI from :func:`design_pi` defaults + feed-forward."""
    return BoostController(design_pi(), sample_time=sample_time, name="nominal")


def detuned_controller(sample_time: float = SAMPLE_TIME) -> BoostController:
    """Deliberately bad variant for regression tests: PI gains ×0.3, no feed-forward."""
    return BoostController(
        design_pi().scaled(0.3),
        sample_time=sample_time,
        feedforward=False,
        integration_window=math.inf,
        name="detuned",
    )


def make_controller(name: str, sample_time: float = SAMPLE_TIME) -> BoostController:
    """Controller by name (one of :data:`CONTROLLERS`).

    Raises
    ------
    ScenarioError
        If ``name`` is unknown.
    """
    if name == "nominal":
        return nominal_controller(sample_time)
    if name == "detuned":
        return detuned_controller(sample_time)
    raise ScenarioError(f"unknown controller `{name}`; known: {', '.join(CONTROLLERS)}")
