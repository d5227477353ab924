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
from collections.abc import Callable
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
        # python-control designs and discretises; the matrices are then kept as Python floats
        # so that a sample costs float arithmetic only (numpy on 1x1 and 2x2 arrays costs
        # microseconds per operation).
        self._pre: tuple[float, ...] | None = None
        if self.prefilter_tau > 0:
            pre = control.tf([1.0], [self.prefilter_tau**2, 2 * self.prefilter_tau, 1.0])
            fd = control.c2d(control.ss(pre), self.sample_time, method="zoh")
            fa = np.asarray(fd.A, dtype=float)
            fb = np.asarray(fd.B, dtype=float)[:, 0]
            fc = np.asarray(fd.C, dtype=float)[0, :]
            f_dc = np.linalg.solve(np.eye(fa.shape[0]) - fa, fb)
            # a second-order transfer function has two states
            self._pre = (*fa.ravel().tolist(), *fb.tolist(), *fc.tolist(),
                         float(np.asarray(fd.D, dtype=float)[0, 0]), *f_dc.tolist())
        sysd = control.c2d(control.ss(self.design.transfer_function()), self.sample_time,
                           method="tustin")
        # (A, B, C, D) of the discrete controller: nested lists of floats (n states: 1 for a
        # PI, 0 for a P, 2 for a PID); the common one-state case runs on scalars in update()
        self._ss = (np.asarray(sysd.A, dtype=float).tolist(),
                    np.asarray(sysd.B, dtype=float)[:, 0].tolist(),
                    np.asarray(sysd.C, dtype=float)[0, :].tolist(),
                    float(np.asarray(sysd.D, dtype=float)[0, 0]))
        self._n = len(self._ss[1])
        ff: Callable[[float], float] = self.hydraulics.plunger_position
        if type(self.hydraulics) is NominalHydraulics:  # not a subclass with its own map
            ff = self.hydraulics.plunger_position_function()
        self._ff = ff if self.feedforward else None
        self._cmd_step = (self.command_rate_limit * self.sample_time
                          if math.isfinite(self.command_rate_limit) else None)
        self._ref_step = (self.rate_limit * self.sample_time
                          if math.isfinite(self.rate_limit) else None)
        self.reset()

    @property
    def state(self) -> np.ndarray:
        """Copy of the discrete controller state (the integrator)."""
        return np.array(self._x, dtype=float)

    def reset(self) -> None:
        """Zero the controller state; the reference path restarts from the next measurement."""
        self._x: list[float] = [0.0] * self._n
        self._r: float | None = None
        self._u: float | None = None
        self._xf0 = self._xf1 = 0.0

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
        p = float(measured_bar)
        pre = self._pre
        r_prev = self._r
        if r_prev is None:  # start the reference path from where the plant is
            r_prev = p
            if pre is not None:
                self._xf0, self._xf1 = pre[9] * p, pre[10] * p
        step = self._ref_step
        r_l = r if step is None else r_prev + min(max(r - r_prev, -step), step)
        self._r = r_l
        if pre is not None:
            x0, x1 = self._xf0, self._xf1
            self._xf0 = pre[0] * x0 + pre[1] * x1 + pre[4] * r_l
            self._xf1 = pre[2] * x0 + pre[3] * x1 + pre[5] * r_l
            r_l = pre[6] * x0 + pre[7] * x1 + pre[8] * r_l
        e = r_l - p
        ff = self._ff
        u_ff = ff(r_l) if ff is not None else 0.0
        a, b, c, d = self._ss
        x = self._x
        if self._n == 1:
            x0 = x[0]
            u = u_ff + c[0] * x0 + d * e
            x_next = [a[0][0] * x0 + b[0] * e]
            delta = c[0] * (x_next[0] - x0)
        else:
            n = range(self._n)
            u = u_ff + sum(c[j] * x[j] for j in n) + d * e
            x_next = [sum(a[i][j] * x[j] for j in n) + b[i] * e for i in n]
            delta = sum(c[j] * (x_next[j] - x[j]) for j in n)
        hi, lo = self.u_max, self.u_min
        du = self._cmd_step
        if du is not None and self._u is not None:
            hi, lo = min(hi, self._u + du), max(lo, self._u - du)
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
