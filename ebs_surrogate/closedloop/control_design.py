"""Design of the boost controller's PI gains on a linearised plant (python-control).

Design (:func:`design_pi`).  Around an operating pressure ``p_op`` the plant from plunger command
(mm) to system pressure (bar) is linearised as

    G(s) = K_h(p_op) · 1 / ((s/ω_pos + 1)(s/ω_in + 1)) · e^(−s T_d)

* ``K_h = dp/dx = A_p / V'_total(p)`` (bar/mm), the local hydraulic stiffness of the reference
  plant's steady-state volume demand (:func:`ebs_surrogate.plant.params.volume_demand_m3`:
  caliper pressure–volume curves plus the compressed chamber fluid, see
  ``docs/reference_plant.md``): 1.07 bar/mm at 2 bar, 4.4 at 10 bar, 11.2 at 50 bar, 17.9 at
  100 bar, 30.5 at 200 bar;
* the servo-closed actuator as a second-order lag: position loop ω_pos = 250 1/s and the inner
  speed/current loops lumped into ω_in = 1000 1/s;
* ``T_d`` = 1.5 ms (half a sample of zero-order hold plus one sample of computation), as a
  third-order Padé approximant.

The plant is type 0, so the PI controller ``C(s) = K_p + K_i/s`` sets the loop crossover with its
integral term.  The PI zero is put at ``ω_z = K_i/K_p = 2 ω_c`` (integral-dominated, the zero adds
phase lead near crossover) and ``K_p`` is solved for ``|C(jω_c) G(jω_c)| = 1``.  The nominal design
uses ``p_op`` = 100 bar and ``ω_c`` = 40 rad/s (6.4 Hz), which gives

* ``K_p`` = 0.0254 mm/bar, ``K_i`` = 2.03 mm/(bar·s);
* at 100 bar: crossover 40 rad/s, phase margin 102°, gain margin 18.9 dB;
* at 200 bar (stiffest): crossover 85 rad/s, phase margin 106°, gain margin 14.2 dB;
* at 50 bar: crossover 24 rad/s, phase margin 98°; at 5 bar: crossover 4.4 rad/s, phase margin
  92° (the feed-forward does the work at low pressure, where the plant is soft).

ω_c = 80 rad/s (K_i = 4.2) looks fine on the linear model (phase margin 87°) but limit-cycles on
the physics plant (servo overshoot, seal friction, chamber pressure leading the calipers), so the
design keeps a factor 2 in reserve.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import control
import numpy as np

from ..plant.params import (
    PlantParams,
    volume_demand_compliance_m3_per_Pa,
    volume_demand_curve,
    volume_demand_m3,
)

__all__ = [
    "Feedforward",
    "NominalHydraulics",
    "ServoModel",
    "PIDesign",
    "linearised_plant",
    "design_pi",
]


class Feedforward(Protocol):
    """A feed-forward map from pressure demand (bar) to plunger position (mm)."""

    def plunger_position(self, p_bar: float) -> float:
        """Plunger position (mm) that gives pressure ``p_bar`` (bar) at rest."""
        ...


@dataclass(frozen=True)
class NominalHydraulics:
    """Nominal hydraulic volume demand of the brake system, from the reference plant's parameters.

    The steady-state volume the plunger displaces to reach a pressure is
    :func:`ebs_surrogate.plant.params.volume_demand_m3` (four calipers on their
    pressure-volume curves plus the compressed chamber fluid); this class gives it in the
    controller's units (bar, cm³, mm).

    Parameters
    ----------
    params : PlantParams
        Reference-plant parameters (default ``PlantParams()``); a user with better data for
        the brake system passes their own.
    """

    params: PlantParams = field(default_factory=PlantParams)

    @property
    def piston_area_cm2(self) -> float:
        """Plunger area in cm²."""
        return self.params.area_m2 * 1e4

    @property
    def stroke_mm(self) -> float:
        """Plunger stroke in mm."""
        return self.params.stroke_m * 1e3

    def volume(self, p_bar: float) -> float:
        """Fluid volume (cm³) the plunger must displace to reach pressure ``p_bar`` (bar)."""
        return volume_demand_m3(self.params, max(float(p_bar), 0.0) * 1e5) * 1e6

    def compliance(self, p_bar: float) -> float:
        """``dV/dp`` in cm³/bar at pressure ``p_bar``."""
        return volume_demand_compliance_m3_per_Pa(self.params, float(p_bar) * 1e5) * 1e11

    def plunger_position(self, p_bar: float) -> float:
        """Nominal plunger position (mm) for pressure ``p_bar``: ``V_total(p) / A_p``."""
        return 10.0 * self.volume(p_bar) / self.piston_area_cm2

    def plunger_position_function(self) -> Callable[[float], float]:
        """:meth:`plunger_position` with the parameters bound once (for every sample)."""
        curve = volume_demand_curve(self.params)
        area = self.piston_area_cm2

        def plunger_position(p_bar: float) -> float:
            p = float(p_bar)
            return 10.0 * (curve((0.0 if p < 0.0 else p) * 1e5) * 1e6) / area  # max(p, 0.0)

        return plunger_position

    def stiffness(self, p_bar: float) -> float:
        """Local hydraulic gain ``dp/dx`` in bar/mm at pressure ``p_bar``."""
        return self.piston_area_cm2 / (10.0 * self.compliance(p_bar))


@dataclass(frozen=True)
class ServoModel:
    """Linear model of the servo-closed actuator from plunger command to plunger position.

    Parameters
    ----------
    omega_position : float
        Position-loop bandwidth (1/s).
    omega_inner : float
        Lumped speed- and current-loop bandwidth (1/s).
    delay_s : float
        Pure delay (s): zero-order hold and computation.
    """

    omega_position: float = 250.0
    omega_inner: float = 1000.0
    delay_s: float = 1.5e-3


def linearised_plant(
    hydraulics: NominalHydraulics, p_op: float, servo: ServoModel | None = None
) -> control.TransferFunction:
    """Plunger command (mm) → pressure (bar) transfer function at ``p_op`` bar.

    Returns ``K_h(p_op) / ((s/ω_pos + 1)(s/ω_in + 1))`` times a third-order Padé delay.
    """
    sv = servo if servo is not None else ServoModel()
    s = control.tf("s")
    lag = 1 / ((s / sv.omega_position + 1) * (s / sv.omega_inner + 1))
    if sv.delay_s > 0:
        num, den = control.pade(sv.delay_s, 3)
        lag = lag * control.tf(num, den)
    return hydraulics.stiffness(p_op) * lag


@dataclass(frozen=True)
class PIDesign:
    """Gains of a PI pressure controller and the margins they give at the design point.

    Parameters
    ----------
    kp : float
        Proportional gain (mm/bar).
    ki : float
        Integral gain (mm/(bar·s)).
    p_op : float
        Design operating pressure (bar).
    crossover : float
        Gain crossover at ``p_op`` (rad/s).
    phase_margin : float
        Phase margin at ``p_op`` (degrees).
    gain_margin_db : float
        Gain margin at ``p_op`` (dB).
    """

    kp: float
    ki: float
    p_op: float = math.nan
    crossover: float = math.nan
    phase_margin: float = math.nan
    gain_margin_db: float = math.nan

    def transfer_function(self) -> control.TransferFunction:
        """Continuous controller ``K_p + K_i / s`` (mm per bar)."""
        return control.tf([self.kp, self.ki], [1.0, 0.0])

    def scaled(self, factor: float) -> PIDesign:
        """Both gains multiplied by ``factor`` (margins no longer apply: set to nan)."""
        return PIDesign(self.kp * factor, self.ki * factor, self.p_op)


def design_pi(
    hydraulics: NominalHydraulics | None = None,
    *,
    p_op: float = 100.0,
    crossover: float = 40.0,
    zero_ratio: float = 2.0,
    servo: ServoModel | None = None,
) -> PIDesign:
    """Loop-shaping PI design on the linearised plant.

    Parameters
    ----------
    hydraulics : NominalHydraulics, optional
        Nominal P–V data (defaults to the reference plant's).
    p_op : float
        Operating pressure of the linearisation (bar).
    crossover : float
        Wanted gain crossover ``ω_c`` (rad/s).
    zero_ratio : float
        PI zero ``K_i/K_p`` as a multiple of ``ω_c``.
    servo : ServoModel, optional
        Actuator model.

    Returns
    -------
    PIDesign
        Gains with the achieved crossover, phase margin and gain margin at ``p_op``.
    """
    if crossover <= 0 or zero_ratio <= 0:
        raise ValueError("`crossover` and `zero_ratio` must be positive")
    hyd = hydraulics if hydraulics is not None else NominalHydraulics()
    plant = linearised_plant(hyd, p_op, servo)
    wz = zero_ratio * crossover
    g = complex(plant(1j * crossover))
    kp = 1.0 / (abs(1.0 + wz / (1j * crossover)) * abs(g))
    ki = kp * wz
    design = PIDesign(kp, ki)
    gm, pm, _, wc = control.margin(design.transfer_function() * plant)
    return PIDesign(kp, ki, p_op, float(wc), float(pm), float(20 * np.log10(gm)))
