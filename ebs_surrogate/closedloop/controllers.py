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
from threadpoolctl import threadpool_limits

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
        # microseconds per operation).  On one BLAS thread: c2d's matrix exponential otherwise
        # wakes OpenBLAS's workers, which spin for about 0.1 s afterwards and take a core from
        # the closed loop that follows (on two cores, the loop ran ~1.6x slower).
        with threadpool_limits(limits=1, user_api="blas"):
            self._pre, self._ss = _discretise(self.design, self.sample_time, self.prefilter_tau)
        self._n = len(self._ss[1])
        ff: Callable[[float], float] = self.hydraulics.plunger_position
        # the nominal curve is a pure function (and gives 0.0 for -0.0): its value for an
        # unchanged argument is reused; another map (a subclass, a user's) is called every sample
        self._ff_reuse = False
        if type(self.hydraulics) is NominalHydraulics:  # not a subclass with its own map
            ff = self.hydraulics.plunger_position_function()
            self._ff_reuse = True
        self._ff = ff if self.feedforward else None
        self._cmd_step = (self.command_rate_limit * self.sample_time
                          if math.isfinite(self.command_rate_limit) else None)
        self._ref_step = (self.rate_limit * self.sample_time
                          if math.isfinite(self.rate_limit) else None)
        self.reset()

    @property
    def state(self) -> np.ndarray:
        """Copy of the discrete controller state (the integrator)."""
        return np.array(self._state(), dtype=float)

    def reset(self) -> None:
        """Zero the controller state; the reference path restarts from the next measurement."""
        self._update, self._state = _sample_function(self)

    def update(self, reference_bar: float, measured_bar: float) -> float:
        """One controller sample: return the plunger command (mm) for the coming interval.

        Parameters
        ----------
        reference_bar : float
            Pressure demand (bar).
        measured_bar : float
            Measured system pressure (bar).
        """
        return self._update(reference_bar, measured_bar)

    @property
    def update_function(self) -> Callable[[float, float], float]:
        """:meth:`update` without the method call (for a loop); valid until :meth:`reset`."""
        return self._update


_StateSpace = tuple[list[list[float]], list[float], list[float], float]


def _discretise(design: PIDesign, sample_time: float, prefilter_tau: float
                ) -> tuple[tuple[float, ...] | None, _StateSpace]:
    """The prefilter and controller of :class:`BoostController` discretised, as Python floats.

    Returns
    -------
    pre : tuple of float or None
        ZOH prefilter ``1/(tau s + 1)^2``: ``A`` (4, row-major), ``B`` (2), ``C`` (2), ``D`` and
        the state per unit of a settled input (2); None without a prefilter.
    ss : tuple
        ``(A, B, C, D)`` of ``c2d(design, sample_time, "tustin")`` as nested lists of floats
        (n states: 1 for a PI, 0 for a P, 2 for a PID).
    """
    pre_coef: tuple[float, ...] | None = None
    if prefilter_tau > 0:
        pre = control.tf([1.0], [prefilter_tau**2, 2 * prefilter_tau, 1.0])
        fd = control.c2d(control.ss(pre), sample_time, method="zoh")
        fa = np.asarray(fd.A, dtype=float)
        fb = np.asarray(fd.B, dtype=float)[:, 0]
        fc = np.asarray(fd.C, dtype=float)[0, :]
        f_dc = np.linalg.solve(np.eye(fa.shape[0]) - fa, fb)
        # a second-order transfer function has two states
        pre_coef = (*fa.ravel().tolist(), *fb.tolist(), *fc.tolist(),
                    float(np.asarray(fd.D, dtype=float)[0, 0]), *f_dc.tolist())
    sysd = control.c2d(control.ss(design.transfer_function()), sample_time, method="tustin")
    ss = (np.asarray(sysd.A, dtype=float).tolist(),
          np.asarray(sysd.B, dtype=float)[:, 0].tolist(),
          np.asarray(sysd.C, dtype=float)[0, :].tolist(),
          float(np.asarray(sysd.D, dtype=float)[0, 0]))
    return pre_coef, ss


def _sample_function(ctl: BoostController
                     ) -> tuple[Callable[[float, float], float], Callable[[], list[float]]]:
    """The controller sample of ``ctl`` from a zero state, and a reader of its PI state.

    Every coefficient is read once into a local of the closure and the state lives in its
    cells, so a sample costs float arithmetic and no attribute look-up.  The nominal
    feed-forward of an unchanged shaped reference (a held demand once the prefilter has
    settled) is not evaluated again: it is a pure function of that reference, so the command is
    the same bit for bit.
    """
    pre = ctl._pre
    has_pre = pre is not None
    p00, p01, p10, p11, pb0, pb1, pc0, pc1, pd, pdc0, pdc1 = pre if pre is not None else (0.0,) * 11
    ref_step = ctl._ref_step
    ss_a, ss_b, ss_c, ss_d = ctl._ss
    n_x = ctl._n
    a00 = ss_a[0][0] if n_x == 1 else 0.0
    b0 = ss_b[0] if n_x == 1 else 0.0
    c0 = ss_c[0] if n_x == 1 else 0.0
    d = ss_d
    ff = ctl._ff
    reuse = ctl._ff_reuse
    cmd_step = ctl._cmd_step
    u_max, u_min = ctl.u_max, ctl.u_min
    window = ctl.integration_window
    x0 = 0.0                      # the one PI state (n_x == 1)
    xs = [0.0] * n_x              # the states otherwise
    r_prev: float | None = None   # the rate-limited reference of the last sample
    u_prev: float | None = None   # the last command
    xf0 = xf1 = 0.0               # prefilter state
    ff_r, ff_u = math.nan, 0.0    # the last feed-forward argument and value

    def update(reference_bar: float, measured_bar: float) -> float:
        nonlocal x0, xs, r_prev, u_prev, xf0, xf1, ff_r, ff_u
        r = float(reference_bar)
        p = float(measured_bar)
        r_0 = r_prev
        if r_0 is None:  # start the reference path from where the plant is
            r_0 = p
            if has_pre:
                xf0, xf1 = pdc0 * p, pdc1 * p
        if ref_step is None:
            r_l = r
        else:  # r_0 + min(max(r - r_0, -ref_step), ref_step)
            dr = r - r_0
            if dr > ref_step:
                dr = ref_step
            elif dr < -ref_step:
                dr = -ref_step
            r_l = r_0 + dr
        r_prev = r_l
        if has_pre:
            f0, f1 = xf0, xf1
            xf0 = p00 * f0 + p01 * f1 + pb0 * r_l
            xf1 = p10 * f0 + p11 * f1 + pb1 * r_l
            r_l = pc0 * f0 + pc1 * f1 + pd * r_l
        e = r_l - p
        if ff is None:
            u_ff = 0.0
        elif r_l == ff_r and reuse:
            u_ff = ff_u
        else:
            u_ff = ff_u = ff(r_l)
            ff_r = r_l
        if n_x == 1:
            x = x0
            u = u_ff + c0 * x + d * e
            x_next = a00 * x + b0 * e
            delta = c0 * (x_next - x)
        else:
            xl = xs
            n = range(n_x)
            u = u_ff + sum(ss_c[j] * xl[j] for j in n) + d * e
            xl_next = [sum(ss_a[i][j] * xl[j] for j in n) + ss_b[i] * e for i in n]
            delta = sum(ss_c[j] * (xl_next[j] - xl[j]) for j in n)
        hi, lo = u_max, u_min
        if cmd_step is not None and u_prev is not None:
            hi, lo = min(hi, u_prev + cmd_step), max(lo, u_prev - cmd_step)
        keep = abs(e) > window
        if u > hi:
            u = hi
            if delta > 0:
                keep = True
        elif u < lo:
            u = lo
            if delta < 0:
                keep = True
        if not keep:
            if n_x == 1:
                x0 = x_next
            else:
                xs = xl_next
        u_prev = u
        return u

    def state() -> list[float]:
        return [x0] if n_x == 1 else list(xs)

    return update, state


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
