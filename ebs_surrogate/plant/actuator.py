"""The plunger actuator (servo, motor, screw, chamber, valves, calipers) with its fast integrator.

State ``x = (s, w, i, x_i, p_c, p_f, p_r)``: plunger travel [m], rotor speed [rad/s], motor
current [A], speed-loop integrator [A], chamber, front-caliper and rear-caliper pressure [Pa]
(each front and each rear caliper is identical, so the pairs are lumped with a factor 2).

One sub-step of length ``h`` (default 0.25 ms, four per 1 ms sample):

1. servo: ``w_ref = clip(k_pos (s_cmd - s) / r, +-w_max)``,
   ``i_ref = clip(i_ff + kp (w_ref - w) + x_i, i_lo, i_hi)`` with ``i_ff = r A_p p_c / (eta_f K_t)``
   and the voltage limit ``i_hi/lo = +-min(I_max, (+-V_bat - K_e w) / R)``; back-calculation
   ``x_i' = ki (w_ref - w) + k_aw (i_ref - u)`` (explicit Euler);
2. current lag, exact: ``i <- i + (i_ref - i) (1 - exp(-h / tau_i))``;
3. rotor ``J w' = K_t i - T_L - T_c tanh(w/w_s) - B w`` with
   ``T_L = r F_h e(w) + r F_seal tanh(w/w_s) / eta_f``, ``e = 1/eta_f`` when applying and
   ``eta_b`` when back-driven; written as ``r F_h e_m + r |F_h| e_d sign(w)`` with
   ``e_m, e_d`` the mean and half-difference, the ``sign`` part either sharp with sticking at
   ``w = 0`` (Karnopp) or ``tanh(w / w_eta)``; the smooth friction terms are linearly implicit;
   then ``s <- s + h r w`` with inelastic end stops at 0 and ``s_max``;
4. hydraulics, linearly implicit Euler in ``(p_c, p_f, p_r)`` w.r.t. the valve conductances
   ``G = dQ/d(dp)`` (the chamber time constant is about 70 us, shorter than ``h``):
   ``Q = C dp / (dp^2 + dp_tr^2)^(1/4)``, caliper compliance from the P-V curve (constant
   below 0), chamber compliance ``(V_0 + A_p (s_max - s)) / beta`` plus a cavitation compliance
   below 0 that keeps ``p_c > -p_cav``; the calipers and the chamber then take up exactly the
   volumes of the linear step (mass conserving, see ``_chamber_take_up``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from math import exp, log1p

from ..errors import DataError
from ..units import SAMPLE_TIME
from .params import PlantParams

__all__ = ["ActuatorPlant", "N_STATES", "STATE_NAMES"]

#: Names of the entries of :meth:`ActuatorPlant.get_state`.
STATE_NAMES: tuple[str, ...] = (
    "plunger_m",
    "speed_rad_s",
    "current_A",
    "speed_integrator_A",
    "chamber_Pa",
    "front_Pa",
    "rear_Pa",
)
N_STATES = len(STATE_NAMES)

State = tuple[float, float, float, float, float, float, float]


def kernel_constants(p: PlantParams, substep: float) -> tuple[float, ...]:
    """Pack the constants the inner loop needs for one sub-step of ``substep`` s into a tuple."""
    h = substep
    ap = p.area_m2
    r = p.lead_m_per_rad
    ea, eb = 1.0 / p.eta_apply, p.eta_backdrive
    return (
        h,
        p.k_pos_1_s / r,
        p.w_ref_max_rad_s,
        r * ap / (p.eta_apply * p.k_t_Nm_per_A),
        p.kp_speed_A_s_per_rad,
        p.ki_speed_A_per_rad,
        p.k_aw_1_s,
        p.k_t_Nm_per_A,
        p.v_bat_V,
        1.0 / p.r_motor_ohm,
        p.i_max_A,
        1.0 - math.exp(-h / p.tau_i_s),
        ap,
        r,
        p.f_seal0_N,
        p.k_seal,
        p.t_coulomb_Nm,
        1.0 / p.eta_apply,
        0.5 * (ea + eb),
        0.5 * (ea - eb),
        p.b_visc_Nms_per_rad,
        1.0 / p.w_s_rad_s,
        p.w_eta_rad_s,
        p.j_rotor_kgm2,
        p.stroke_m,
        p.v_dead_m3,
        1.0 / p.beta_Pa,
        p.p_cav_Pa,
        p.v_cav_m3 * p.p_cav_Pa,
        p.valve_coeff,
        p.dp_tr_Pa**2,
        p.front_v_g_m3 / p.front_p_g_Pa,
        1.0 / p.front_p_g_Pa,
        p.front_v_s_m3,
        p.front_p_s_Pa,
        p.rear_v_g_m3 / p.rear_p_g_Pa,
        1.0 / p.rear_p_g_Pa,
        p.rear_v_s_m3,
        p.rear_p_s_Pa,
        p.front_v_g_m3,
        p.rear_v_g_m3,
        p.port_travel_m,
        p.port_coeff_ratio * p.valve_coeff,
    )


def _caliper_take_up(p: float, dv: float, c: float, c0: float, vg: float, ig: float, vs: float,
                     ps: float, cg: float) -> float:
    """Caliper pressure after taking up ``dv`` m3: a linear step, then one Newton step on the
    P-V curve ``vg (1 - exp(-p ig)) + vs log1p(p / ps)`` (``c0 p`` below zero), so the caliper
    holds exactly the volume the chamber gave away (mass conserving)."""
    if p > 0.0:
        vt = vg * (1.0 - exp(-p * ig)) + vs * log1p(p / ps) + dv
    else:
        vt = c0 * p + dv
    p1 = p + dv / c
    if p1 > 0.0:
        e1 = exp(-p1 * ig)
        return p1 - (vg * (1.0 - e1) + vs * log1p(p1 / ps) - vt) / (cg * e1 + vs / (ps + p1))
    return vt / c0


def _chamber_take_up(p: float, dv: float, c_new: float, c_old: float, pcav: float,
                     vcav: float) -> float:
    """Chamber pressure after taking up ``dv`` m3 (mass conserving).

    The chamber holds the volume ``W(p) = c p + V(p)``: ``c = (V_0 + A_p (s_max - s)) / beta``
    for the fluid (``c_old`` before the plunger moved, ``c_new`` after) and the cavitation part
    ``V(p) = v_cav p / (p + p_cav)`` below zero (minus the void volume).  The new pressure solves
    ``c_new p' + V(p') = c_old p + V(p) + dv`` exactly: linear above zero, a quadratic below, whose
    root lies in ``(-p_cav, 0)`` because ``V`` falls to minus infinity at ``-p_cav``.  A linear
    step with the compliance frozen at the start of the sub-step lost fluid on every release
    into cavitation, so the volume needed for a pressure crept up over a run.
    """
    target = c_old * p + dv
    if p < 0.0:
        target += vcav * p / (p + pcav)
    if target >= 0.0:
        return target / c_new
    # c p^2 + b p + q = 0 with b, q > 0: the root nearer zero, in the cancellation-free form
    b = c_new * pcav + vcav - target
    q = -target * pcav
    return -2.0 * q / (b + math.sqrt(b * b - 4.0 * c_new * q))


def advance(x: State, cmd_m: float, n_sub: int, k: tuple[float, ...]) -> State:
    """Advance the actuator state by ``n_sub`` sub-steps holding the command ``cmd_m`` [m].

    Pure function of plain floats (see the module docstring for the scheme).
    """
    (h, kpos_r, wmax, kff, kp, ki, kaw, kt, vbat, inv_r, imax, alpha, ap, r, fs0, ks, tc,
     inv_etaf, em, ed, bv, inv_ws, w_eta, jr, smax, v0, inv_beta, pcav, vcav_pcav, cv, tr2,
     cgf, igf, vsf, psf, cgr, igr, vsr, psr, vgf, vgr, sport, cport) = k
    s, w, i, xi, pc, pf, pr = x
    tanh = math.tanh
    exp = math.exp
    sqrt = math.sqrt
    inv_sport = 1.0 / sport
    vcav = vcav_pcav / pcav
    cf0 = cgf + vsf / psf
    cr0 = cgr + vsr / psr
    jh = jr / h
    inv_h = 1.0 / h
    inv_weta = 1.0 / w_eta if w_eta > 0.0 else 0.0
    for _ in range(n_sub):
        # 1. servo
        wr = kpos_r * (cmd_m - s)
        if wr > wmax:
            wr = wmax
        elif wr < -wmax:
            wr = -wmax
        ew = wr - w
        u = kff * pc + kp * ew + xi
        bemf = kt * w
        hi = (vbat - bemf) * inv_r
        if hi > imax:
            hi = imax
        lo = (-vbat - bemf) * inv_r
        if lo < -imax:
            lo = -imax
        if hi < lo:
            hi = lo
        iref = hi if u > hi else (lo if u < lo else u)
        xi += h * (ki * ew + kaw * (iref - u))
        # 2. current lag
        i += (iref - i) * alpha
        # 3. rotor and plunger
        fh = ap * pc
        fseal = fs0 + ks * fh if fh > 0.0 else fs0
        cs = tc + r * fseal * inv_etaf
        csh = r * (fh if fh > 0.0 else -fh) * ed
        tdrive = kt * i - r * fh * em
        t = tanh(w * inv_ws)
        tsm = cs * t + bv * w
        dsm = cs * (1.0 - t * t) * inv_ws + bv
        if w_eta > 0.0:
            te = tanh(w * inv_weta)
            wn = w + (tdrive - csh * te - tsm) / (jh + dsm + csh * (1.0 - te * te) * inv_weta)
        elif w > 0.0:
            wn = w + (tdrive - csh - tsm) / (jh + dsm)
            if wn < 0.0:
                wn = 0.0
        elif w < 0.0:
            wn = w + (tdrive + csh - tsm) / (jh + dsm)
            if wn > 0.0:
                wn = 0.0
        elif tdrive > csh:
            wn = (tdrive - csh) / (jh + dsm)
        elif tdrive < -csh:
            wn = (tdrive + csh) / (jh + dsm)
        else:
            wn = 0.0
        sn = s + h * r * wn
        if sn <= 0.0:
            sn = 0.0
            if wn < 0.0:
                wn = 0.0
        elif sn >= smax:
            sn = smax
            if wn > 0.0:
                wn = 0.0
        qp = ap * (sn - s) * inv_h
        s = sn
        w = wn
        # 4. hydraulics (linearly implicit)
        cf_new = cc = (v0 + ap * (smax - s)) * inv_beta
        if pc < 0.0:
            d = pc + pcav
            if d < 0.01 * pcav:
                d = 0.01 * pcav
            cc += vcav_pcav / (d * d)
        dp = pc - pf
        uu = dp * dp + tr2
        q4 = sqrt(sqrt(uu))
        qf = cv * dp / q4
        gf = cv / q4 * (1.0 - 0.5 * dp * dp / uu)
        cf = cgf * exp(-pf * igf) + vsf / (psf + pf) if pf > 0.0 else cf0
        dp = pc - pr
        uu = dp * dp + tr2
        q4 = sqrt(sqrt(uu))
        qr = cv * dp / q4
        gr = cv / q4 * (1.0 - 0.5 * dp * dp / uu)
        cr = cgr * exp(-pr * igr) + vsr / (psr + pr) if pr > 0.0 else cr0
        # compensation port: open to the reservoir (p = 0) while the plunger is home
        if s < sport:
            uu = pc * pc + tr2
            q4 = sqrt(sqrt(uu))
            open_ = cport * (1.0 - s * inv_sport)
            qres = open_ * pc / q4
            gres = open_ / q4 * (1.0 - 0.5 * pc * pc / uu)
        else:
            qres = 0.0
            gres = 0.0
        bf = 1.0 / (cf + h * gf)
        br = 1.0 / (cr + h * gr)
        af = cf * bf
        ar = cr * br
        dpc = h * (qp - qres - 2.0 * (qf * af + qr * ar)) / (
            cc + h * (gres + 2.0 * (gf * af + gr * ar))
        )
        # the chamber takes up cc * dpc; the new pressure holds exactly that volume
        # (mass conserving through cavitation and the moving plunger)
        pc = _chamber_take_up(pc, cc * dpc, cf_new, cf_new + qp * h * inv_beta, pcav, vcav)
        # calipers: linear step, then one Newton step on the P-V curve so that each caliper
        # takes up exactly the volume the chamber gave away (mass conserving)
        dvf = h * (qf + gf * dpc) * bf * cf
        dvr = h * (qr + gr * dpc) * br * cr
        if -1e-14 < dvf < 1e-14:  # below ~0.01 Pa: the linear step is exact enough
            pf += dvf / cf
        else:
            pf = _caliper_take_up(pf, dvf, cf, cf0, vgf, igf, vsf, psf, cgf)
        if -1e-14 < dvr < 1e-14:
            pr += dvr / cr
        else:
            pr = _caliper_take_up(pr, dvr, cr, cr0, vgr, igr, vsr, psr, cgr)
    return (s, w, i, xi, pc, pf, pr)


class ActuatorPlant:
    """The actuator alone, driven by the plunger position command (the closed-loop plant).

    Parameters
    ----------
    params : PlantParams, optional
        Plant parameters; defaults to ``PlantParams()``.

    Notes
    -----
    Starts at rest (plunger home, all pressures 0). :meth:`step` holds the command for one
    controller sample and integrates with ``ceil(dt / params.substep_s)`` sub-steps.
    The state is a tuple of plain floats (:meth:`get_state` / :meth:`set_state`), so that a
    save - step - restore - step sequence is bit-identical.
    """

    def __init__(self, params: PlantParams | None = None) -> None:
        self.params = params if params is not None else PlantParams()
        self._x: State = (0.0,) * N_STATES  # type: ignore[assignment]
        self._last_dt = -1.0
        self._last_n = 0
        self._last_k: tuple[float, ...] = ()

    def reset(self) -> None:
        """Return to rest: plunger home, speed, current and all pressures zero."""
        self._x = (0.0,) * N_STATES  # type: ignore[assignment]

    def step(self, plunger_cmd_mm: float, sample_time: float = SAMPLE_TIME) -> None:
        """Advance by ``sample_time`` seconds holding the plunger command.

        Parameters
        ----------
        plunger_cmd_mm : float
            Plunger position command in mm (used as given; the servo saturates the speed).
        sample_time : float
            Sample time in s (> 0).
        """
        if sample_time != self._last_dt:
            if not sample_time > 0.0 or not math.isfinite(sample_time):
                raise DataError(
                    f"`sample_time` must be a positive finite time, got {sample_time!r}"
                )
            n = max(1, math.ceil(sample_time / self.params.substep_s - 1e-9))
            self._last_k = kernel_constants(self.params, sample_time / n)
            self._last_n = n
            self._last_dt = sample_time
        cmd = float(plunger_cmd_mm)
        if not math.isfinite(cmd):
            raise DataError(f"`plunger_cmd_mm` must be finite, got {plunger_cmd_mm!r}")
        self._x = advance(self._x, 1e-3 * cmd, self._last_n, self._last_k)

    def get_state(self) -> tuple[float, ...]:
        """Return the state as a tuple of floats (order: :data:`STATE_NAMES`)."""
        return self._x

    def set_state(self, state: Sequence[float]) -> None:
        """Restore a state returned by :meth:`get_state`."""
        vals = tuple(float(v) for v in state)
        if len(vals) != N_STATES:
            raise DataError(f"`state` has {len(vals)} entries, expected {N_STATES}")
        if not all(math.isfinite(v) for v in vals):
            raise DataError("`state` contains non-finite values")
        self._x = vals  # type: ignore[assignment]

    @property
    def actuator_pressure(self) -> float:
        """Chamber (system) pressure in bar."""
        return self._x[4] * 1e-5

    @property
    def plunger_position(self) -> float:
        """Plunger travel in mm."""
        return self._x[0] * 1e3

    @property
    def actuator_volume(self) -> float:
        """Displaced volume ``A_p s`` in cm3."""
        return self.params.area_m2 * self._x[0] * 1e6

    @property
    def motor_current(self) -> float:
        """Motor current in A."""
        return self._x[2]

    def outputs(self) -> dict[str, float]:
        """Return the outputs by signal name (bar, cm3, mm, A) plus caliper pressures (bar)."""
        x = self._x
        return {
            "actuator_pressure": x[4] * 1e-5,
            "actuator_volume": self.params.area_m2 * x[0] * 1e6,
            "plunger_position": x[0] * 1e3,
            "motor_current": x[2],
            "motor_speed": x[1],
            "front_pressure": x[5] * 1e-5,
            "rear_pressure": x[6] * 1e-5,
        }
