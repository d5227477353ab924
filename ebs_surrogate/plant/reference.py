"""Reference integration of the actuator equations with ``scipy.integrate.solve_ivp``.

The same equations as :mod:`.actuator`, in continuous time (servo included), for checking the
fast fixed-step integrator. Requires the smooth apply/back-drive switch (``w_eta_rad_s > 0``);
the end stops are left out, so keep the command inside the
stroke. The command is held over each sample and ``solve_ivp`` restarts at every sample.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from ..errors import DataError
from ..units import SAMPLE_TIME
from .params import PlantParams

__all__ = ["actuator_rhs", "simulate_actuator_reference"]


def actuator_rhs(x: np.ndarray, cmd_m: float, p: PlantParams) -> list[float]:
    """Time derivative of the actuator state ``x`` (see ``STATE_NAMES``) for command ``cmd_m``."""
    s, w, i, _xi, pc, pf, pr = (float(v) for v in x)
    ap, r = p.area_m2, p.lead_m_per_rad
    ea, eb = 1.0 / p.eta_apply, p.eta_backdrive
    em, ed = 0.5 * (ea + eb), 0.5 * (ea - eb)
    wr = min(max(p.k_pos_1_s / r * (cmd_m - s), -p.w_ref_max_rad_s), p.w_ref_max_rad_s)
    ew = wr - w
    u = r * ap / (p.eta_apply * p.k_t_Nm_per_A) * pc + p.kp_speed_A_s_per_rad * ew + _xi
    hi = min(p.i_max_A, (p.v_bat_V - p.k_t_Nm_per_A * w) / p.r_motor_ohm)
    lo = max(-p.i_max_A, (-p.v_bat_V - p.k_t_Nm_per_A * w) / p.r_motor_ohm)
    hi = max(hi, lo)
    iref = min(max(u, lo), hi)
    dxi = p.ki_speed_A_per_rad * ew + p.k_aw_1_s * (iref - u)
    di = (iref - i) / p.tau_i_s
    fh = ap * pc
    fseal = p.f_seal0_N + p.k_seal * max(fh, 0.0)
    cs = p.t_coulomb_Nm + r * fseal / p.eta_apply
    torque = (
        p.k_t_Nm_per_A * i
        - r * fh * em
        - r * abs(fh) * ed * math.tanh(w / p.w_eta_rad_s)
        - cs * math.tanh(w / p.w_s_rad_s)
        - p.b_visc_Nms_per_rad * w
    )
    dw = torque / p.j_rotor_kgm2
    ds = r * w
    cv, tr2 = p.valve_coeff, p.dp_tr_Pa**2

    def orifice(dp: float, coeff: float) -> float:
        return coeff * dp / (dp * dp + tr2) ** 0.25

    def compliance(pk: float, vg: float, pg: float, vs: float, ps: float) -> float:
        return vg / pg * math.exp(-pk / pg) + vs / (ps + pk) if pk > 0.0 else vg / pg + vs / ps

    qf, qr = orifice(pc - pf, cv), orifice(pc - pr, cv)
    qres = 0.0
    if s < p.port_travel_m:
        qres = orifice(pc, p.port_coeff_ratio * cv * (1.0 - s / p.port_travel_m))
    cc = (p.v_dead_m3 + ap * (p.stroke_m - s)) / p.beta_Pa
    if pc < 0.0:
        cc += p.v_cav_m3 * p.p_cav_Pa / max(pc + p.p_cav_Pa, 0.01 * p.p_cav_Pa) ** 2
    # the chamber fluid shrinks with the plunger: d(c p)/dt = c dp/dt - p A_p ds / beta
    dpc = (ap * ds * (1.0 + pc / p.beta_Pa) - qres - 2.0 * (qf + qr)) / cc
    dpf = qf / compliance(pf, p.front_v_g_m3, p.front_p_g_Pa, p.front_v_s_m3, p.front_p_s_Pa)
    dpr = qr / compliance(pr, p.rear_v_g_m3, p.rear_p_g_Pa, p.rear_v_s_m3, p.rear_p_s_Pa)
    return [ds, dw, di, dxi, dpc, dpf, dpr]


def simulate_actuator_reference(
    plunger_cmd_mm: np.ndarray,
    *,
    sample_time: float = SAMPLE_TIME,
    params: PlantParams | None = None,
    method: str = "LSODA",
    rtol: float = 1e-8,
) -> np.ndarray:
    """Integrate the actuator with ``solve_ivp`` from rest, holding each command for one sample.

    Parameters
    ----------
    plunger_cmd_mm : ndarray of shape (n_samples,)
        Plunger command in mm.
    sample_time : float
        Sample time in s.
    params : PlantParams, optional
        Must have ``w_eta_rad_s > 0``; default ``PlantParams(w_eta_rad_s=2.0)``.
    method : str
        ``solve_ivp`` method (``"LSODA"``, ``"BDF"``, ``"Radau"``).
    rtol : float
        Relative tolerance (absolute tolerances are scaled per state).

    Returns
    -------
    ndarray of shape (n_samples, 7)
        State at the start of each sample (same convention as the simulate functions).
    """
    p = params if params is not None else PlantParams(w_eta_rad_s=2.0)
    if p.w_eta_rad_s <= 0.0:
        raise DataError("`params.w_eta_rad_s` must be > 0 for the reference integration")
    cmd = np.asarray(plunger_cmd_mm, dtype=float) * 1e-3
    atol = rtol * np.array([1e-2, 1e3, 1e2, 1e2, 1e7, 1e7, 1e7])
    x = np.zeros(7)
    out = np.empty((cmd.shape[0], 7))
    for k, c in enumerate(cmd.tolist()):
        out[k] = x
        sol = solve_ivp(
            lambda _t, y, c=c: actuator_rhs(y, c, p),
            (0.0, sample_time),
            x,
            method=method,
            rtol=rtol,
            atol=atol,
        )
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed at sample {k}: {sol.message}")
        x = sol.y[:, -1]
    return out
