"""Parameters of the reference brake module, with the static curves derived from them.

All physical parameters are SI with the unit in the name (``_V``, ``_A``, ``_s``, ``_m``, ``_Pa``,
``_m3``...). The pedal, brake-characteristic and boost-controller parameters act on the module's
signals and therefore use the signal units (mm, bar) -- again named in the field.
Values are engineering estimates for a mid-size car (``docs/reference_plant.md`` gives each
value's unit and origin); the servo and controller gains are tuned estimates (see the field
docstrings).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields

from ..errors import DataError

__all__ = [
    "PlantParams",
    "caliper_volume_m3",
    "caliper_compliance_m3_per_Pa",
    "volume_demand_m3",
    "volume_demand_curve",
    "volume_demand_compliance_m3_per_Pa",
]


@dataclass(frozen=True)
class PlantParams:
    """Every parameter of the reference brake module, SI units unless named.

    ``docs/reference_plant.md`` lists each value with its unit and where it comes from.

    Use :func:`dataclasses.replace` to change values; all fields are checked to be finite.
    """

    # --- supply / inverter / motor
    v_bat_V: float = 12.0
    """Supply voltage (10.5-14 V)."""
    i_max_A: float = 150.0
    """Inverter current limit."""
    tau_i_s: float = 0.4e-3
    """Time constant of the closed current loop (first-order lag)."""
    r_motor_ohm: float = 25e-3
    """Phase-to-phase motor resistance."""
    k_t_Nm_per_A: float = 0.013
    """Torque constant; the back-EMF constant K_e [V s/rad] has the same value."""
    # --- rotor + screw
    j_rotor_kgm2: float = 3.5e-5
    """Rotor + screw inertia."""
    t_coulomb_Nm: float = 0.02
    """Coulomb friction torque of the rotor (``tanh`` regularised)."""
    b_visc_Nms_per_rad: float = 1e-5
    """Viscous friction of the rotor."""
    w_s_rad_s: float = 5.0
    """Velocity scale of the ``tanh`` friction regularisation."""
    lead_m_per_rad: float = 2.0e-4
    """Ball-screw transmission ``r = ds/dtheta`` (1.26 mm per revolution)."""
    eta_apply: float = 0.90
    """Screw efficiency when the motor drives the load (``T_L = r F / eta``)."""
    eta_backdrive: float = 0.80
    """Screw efficiency when the load back-drives the motor (``T_L = r F eta``)."""
    w_eta_rad_s: float = 0.0
    """Regularisation of the apply/back-drive switch: 0 = sharp switch with sticking at zero
    speed (the default; gives the stall pressure ``eta K_t I / (r A_p)``); > 0 = ``tanh`` blend
    with this velocity scale (smooth, used to compare against ``solve_ivp``)."""
    # --- plunger
    bore_m: float = 0.022
    """Plunger bore diameter."""
    stroke_m: float = 0.040
    """Plunger stroke ``s_max`` (15.2 cm3 at 22 mm bore)."""
    f_seal0_N: float = 30.0
    """Seal friction at zero pressure."""
    k_seal: float = 0.02
    """Pressure-proportional seal friction, fraction of the hydraulic force ``A_p p``."""
    # --- fluid and chamber
    beta_Pa: float = 1.2e9
    """Effective bulk modulus of fluid + chamber (0.8-1.6 GPa)."""
    rho_kg_m3: float = 1050.0
    """Brake-fluid density."""
    v_dead_m3: float = 8e-6
    """Dead volume of the plunger chamber at full stroke."""
    p_cav_Pa: float = 0.5e5
    """Depth below atmosphere at which the cavitation (degassing) compliance diverges."""
    v_cav_m3: float = 0.05e-6
    """Cavitation volume scale: ``V_void(p) = v_cav (-p) / (p + p_cav)`` for ``p < 0``."""
    port_travel_m: float = 0.3e-3
    """Compensation (snifter) port: the chamber is open to the reservoir while ``s`` is below
    this travel (fully open at ``s = 0``); it relaxes cavitation and resets the rest pressure."""
    port_coeff_ratio: float = 2.0
    """Orifice coefficient of the fully open port, relative to one valve path."""
    # --- valve path (per wheel)
    orifice_d_m: float = 0.8e-3
    """Equivalent orifice diameter of one valve path."""
    c_d: float = 0.65
    """Discharge coefficient."""
    dp_tr_Pa: float = 0.5e5
    """Laminar/turbulent transition pressure drop of the regularised orifice law."""
    # --- calipers: V(p) = V_g (1 - exp(-p/p_g)) + V_s ln(1 + p/p_s), per caliper
    front_v_g_m3: float = 0.5e-6
    """Front caliper: gap (low-pressure) volume."""
    front_p_g_Pa: float = 3e5
    """Front caliper: pressure scale of the gap volume."""
    front_v_s_m3: float = 0.887e-6
    """Front caliper: stiffness volume scale."""
    front_p_s_Pa: float = 30e5
    """Front caliper: stiffness pressure scale (1.8 cm3 at 100 bar)."""
    rear_v_g_m3: float = 0.3e-6
    """Rear caliper: gap volume."""
    rear_p_g_Pa: float = 3e5
    """Rear caliper: pressure scale of the gap volume."""
    rear_v_s_m3: float = 0.41e-6
    """Rear caliper: stiffness volume scale."""
    rear_p_s_Pa: float = 30e5
    """Rear caliper: stiffness pressure scale (0.9 cm3 at 100 bar)."""
    # --- actuator servo (part of the actuator)
    k_pos_1_s: float = 120.0
    """Position-loop gain: speed reference ``k_pos (s_cmd - s) / r`` (tuned down from the
    estimate 250 1/s, which overshoots the position by about 0.3 mm = 6 bar at full speed)."""
    w_ref_max_rad_s: float = 900.0
    """Speed-reference limit."""
    kp_speed_A_s_per_rad: float = 1.6
    """Speed-loop proportional gain (about 600 rad/s crossover; tuned estimate)."""
    ki_speed_A_per_rad: float = 60.0
    """Speed-loop integral gain (tuned: limits wind-up while the current saturates)."""
    k_aw_1_s: float = 50.0
    """Back-calculation anti-windup gain of the speed loop."""
    substep_s: float = 0.25e-3
    """Nominal integrator sub-step; ``step(dt)`` uses ``ceil(dt / substep_s)`` sub-steps."""
    # --- pedal simulator (travel s in mm)
    pedal_f0_N: float = 8.0
    """Pedal preload force."""
    pedal_k1_N_per_mm: float = 0.5
    """Linear pedal stiffness."""
    pedal_k2_N_per_mm2: float = 0.048
    """Quadratic pedal stiffness beyond the knee."""
    pedal_knee_mm: float = 15.0
    """Travel where the quadratic term starts."""
    pedal_preload_mm: float = 0.5
    """Travel over which the preload builds up (avoids a jump at rest)."""
    pedal_ratio: float = 3.6
    """Pedal lever ratio."""
    sim_piston_area_m2: float = 3.3e-4
    """Pedal-simulator piston area."""
    pedal_hysteresis: float = 0.08
    """Total force hysteresis between apply and release branch (fraction, 5-10 %)."""
    pedal_hyst_travel_mm: float = 0.5
    """Travel needed to switch between the apply and release branch."""
    # --- brake characteristic (pedal_travel mm, mc_pressure bar -> pressure_demand bar)
    char_dead_zone_mm: float = 3.0
    """Pedal dead zone."""
    char_full_travel_mm: float = 80.0
    """Pedal travel that demands ``char_full_bar``."""
    char_full_bar: float = 180.0
    """Demand at full travel."""
    char_blend_lo_bar: float = 30.0
    """Below this travel-based demand the travel map alone is used."""
    char_blend_hi_bar: float = 90.0
    """Above this travel-based demand the mc-pressure map alone is used."""
    char_rate_bar_s: float = 2500.0
    """Demand rate limit (both directions)."""
    char_emergency_rate_mm_s: float = 400.0
    """Pedal speed (over 10 ms) above which an application bypasses the rate limit."""
    # --- production boost controller (1 kHz; mm, bar)
    ctrl_kp_mm_per_bar: float = 0.01
    """Pressure-loop proportional gain (tuned)."""
    ctrl_ki_mm_per_bar_s: float = 1.0
    """Pressure-loop integral gain (tuned)."""
    ctrl_int_band_bar: float = 15.0
    """Conditional integration: integrate only while ``|e|`` is below this band."""
    # --- sensors (rms noise)
    noise_pedal_mm: float = 0.05
    """Pedal-travel sensor noise."""
    noise_mc_bar: float = 0.05
    """Master-cylinder pressure sensor noise."""
    noise_pressure_bar: float = 0.3
    """System-pressure sensor noise."""
    noise_position_mm: float = 0.005
    """Plunger-position (rotor-angle) sensor noise."""
    noise_current_A: float = 0.5
    """Motor-current measurement noise."""

    def __post_init__(self) -> None:
        bad = [f.name for f in fields(self) if not math.isfinite(float(getattr(self, f.name)))]
        if bad:
            raise DataError(f"PlantParams: non-finite values for {', '.join(bad)}")
        must_be_positive = (
            "v_bat_V", "i_max_A", "tau_i_s", "r_motor_ohm", "k_t_Nm_per_A", "j_rotor_kgm2",
            "w_s_rad_s", "lead_m_per_rad", "eta_apply", "eta_backdrive", "bore_m", "stroke_m",
            "beta_Pa", "rho_kg_m3", "v_dead_m3", "p_cav_Pa", "v_cav_m3", "orifice_d_m", "c_d",
            "dp_tr_Pa", "front_p_g_Pa", "front_p_s_Pa", "rear_p_g_Pa", "rear_p_s_Pa",
            "substep_s", "port_travel_m", "sim_piston_area_m2", "char_full_bar",
        )
        neg = [n for n in must_be_positive if float(getattr(self, n)) <= 0.0]
        if neg:
            raise DataError(f"PlantParams: expected > 0 for {', '.join(neg)}")
        if self.char_full_travel_mm <= self.char_dead_zone_mm:
            raise DataError("PlantParams: `char_full_travel_mm` must exceed `char_dead_zone_mm`")
        if self.char_blend_hi_bar <= self.char_blend_lo_bar:
            raise DataError("PlantParams: `char_blend_hi_bar` must exceed `char_blend_lo_bar`")

    @property
    def area_m2(self) -> float:
        """Plunger area ``A_p`` in m2."""
        return 0.25 * math.pi * self.bore_m**2

    @property
    def valve_coeff(self) -> float:
        """``C_d A_v sqrt(2/rho)`` in m3/(s sqrt(Pa))."""
        return self.c_d * 0.25 * math.pi * self.orifice_d_m**2 * math.sqrt(2.0 / self.rho_kg_m3)


def caliper_volume_m3(p_Pa: float, v_g: float, p_g: float, v_s: float, p_s: float) -> float:
    """Volume taken up by one caliper at pressure ``p_Pa`` (linear extension below 0)."""
    if p_Pa >= 0.0:
        return v_g * (1.0 - math.exp(-p_Pa / p_g)) + v_s * math.log1p(p_Pa / p_s)
    return (v_g / p_g + v_s / p_s) * p_Pa


def caliper_compliance_m3_per_Pa(
    p_Pa: float, v_g: float, p_g: float, v_s: float, p_s: float
) -> float:
    """``dV/dp`` of one caliper (constant below 0)."""
    if p_Pa >= 0.0:
        return v_g / p_g * math.exp(-p_Pa / p_g) + v_s / (p_s + p_Pa)
    return v_g / p_g + v_s / p_s


def volume_demand_m3(params: PlantParams, p_Pa: float) -> float:
    """Volume the plunger must displace to reach ``p_Pa`` in steady state (4 calipers + chamber).

    Parameters
    ----------
    params : PlantParams
    p_Pa : float
        System pressure in Pa (values below 0 give 0).

    Returns
    -------
    float
        Volume in m3 (about 5.6 cm3 at 100 bar, 7.3 cm3 at 200 bar).
    """
    return volume_demand_curve(params)(p_Pa)


def volume_demand_curve(params: PlantParams) -> Callable[[float], float]:
    """:func:`volume_demand_m3` with ``params`` bound once, for calls at every sample.

    The parameters are read when the curve is made; each call then costs two caliper
    evaluations and a few float operations (no attribute or property look-ups).

    Parameters
    ----------
    params : PlantParams

    Returns
    -------
    callable
        ``curve(p_Pa) -> m3``, equal to ``volume_demand_m3(params, p_Pa)`` bit for bit.
    """
    front, rear = _calipers(params)
    area, stroke = params.area_m2, params.stroke_m
    v_dead, beta = params.v_dead_m3, params.beta_Pa

    def curve(p_Pa: float) -> float:
        if p_Pa <= 0.0:
            return 0.0
        v_cal = 2.0 * caliper_volume_m3(p_Pa, *front) + 2.0 * caliper_volume_m3(p_Pa, *rear)
        s = min(v_cal / area, stroke)
        v_ch = (v_dead + area * (stroke - s)) / beta * p_Pa
        return v_cal + v_ch

    return curve


def _calipers(params: PlantParams) -> tuple[tuple[float, float, float, float], ...]:
    """P-V parameters ``(V_g, p_g, V_s, p_s)`` of one front and one rear caliper."""
    q = params
    return (
        (q.front_v_g_m3, q.front_p_g_Pa, q.front_v_s_m3, q.front_p_s_Pa),
        (q.rear_v_g_m3, q.rear_p_g_Pa, q.rear_v_s_m3, q.rear_p_s_Pa),
    )


def volume_demand_compliance_m3_per_Pa(params: PlantParams, p_Pa: float) -> float:
    """``dV/dp`` of :func:`volume_demand_m3`: the steady-state compliance of the whole system.

    Parameters
    ----------
    params : PlantParams
    p_Pa : float
        System pressure in Pa (values below 0 are taken as 0).

    Returns
    -------
    float
        Compliance in m3/Pa: the four calipers plus the chamber fluid, whose volume shrinks
        as the plunger advances.
    """
    q = params
    p = max(float(p_Pa), 0.0)
    v_cal = sum(2.0 * caliper_volume_m3(p, *c) for c in _calipers(q))
    c_cal = sum(2.0 * caliper_compliance_m3_per_Pa(p, *c) for c in _calipers(q))
    s = v_cal / q.area_m2
    inside = s < q.stroke_m
    s = min(s, q.stroke_m)
    c_ch = (q.v_dead_m3 + q.area_m2 * (q.stroke_m - s)) / q.beta_Pa
    return c_cal * (1.0 - p / q.beta_Pa if inside else 1.0) + c_ch
