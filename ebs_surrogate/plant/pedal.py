"""Driver-side signal chain of the module: pedal travel -> mc_pressure -> pressure_demand.

* Pedal simulator: ``F_p = F_0 ramp(s) + k_1 s + k_2 max(s - s_knee, 0)^2`` [N, s in mm], with a
  friction-like hysteresis ``F (1 + h/2 z)``, ``z`` in [-1, 1] moving with the travel
  (``dz = ds / s_h``, clipped), and ``mc_pressure = ratio F / A_sim``.
* Brake characteristic: travel map ``p_s = p_full ((s - s_dz)/(s_full - s_dz))^2`` and pressure
  map ``p_m = p_full (mc - mc(s_dz)) / (mc(s_full) - mc(s_dz))``, blended from travel to pressure
  as ``p_s`` rises from ``char_blend_lo_bar`` to ``char_blend_hi_bar`` (smoothstep); rate limit
  ``char_rate_bar_s`` except while an emergency (fast) application is detected from the pedal
  speed over 10 ms.
"""

from __future__ import annotations

from .params import PlantParams

__all__ = ["PedalSimulator", "BrakeCharacteristic", "pedal_force_N", "mc_pressure_nominal_bar"]

_PA_PER_BAR = 1e5


def pedal_force_N(params: PlantParams, travel_mm: float) -> float:
    """Pedal-simulator force without hysteresis, in N, for a pedal travel in mm."""
    s = travel_mm if travel_mm > 0.0 else 0.0
    pre = s / params.pedal_preload_mm if s < params.pedal_preload_mm else 1.0
    knee = s - params.pedal_knee_mm
    f = params.pedal_f0_N * pre + params.pedal_k1_N_per_mm * s
    if knee > 0.0:
        f += params.pedal_k2_N_per_mm2 * knee * knee
    return f


def mc_pressure_nominal_bar(params: PlantParams, travel_mm: float) -> float:
    """Pedal-simulator pressure in bar on the mean (hysteresis-free) branch."""
    return params.pedal_ratio * pedal_force_N(params, travel_mm) / params.sim_piston_area_m2 / (
        _PA_PER_BAR
    )


class PedalSimulator:
    """Pedal simulator with apply/release hysteresis; state is the branch variable ``z``."""

    def __init__(self, params: PlantParams) -> None:
        self.params = params
        self._gain = params.pedal_ratio / params.sim_piston_area_m2 / _PA_PER_BAR
        self.reset()

    def reset(self) -> None:
        """Return to rest (release branch, pedal at 0)."""
        self.z = -1.0
        self.s_prev = 0.0

    def update(self, travel_mm: float) -> float:
        """Take the pedal travel [mm] of this sample and return ``mc_pressure`` [bar]."""
        p = self.params
        z = self.z + (travel_mm - self.s_prev) / p.pedal_hyst_travel_mm
        z = 1.0 if z > 1.0 else (-1.0 if z < -1.0 else z)
        self.z = z
        self.s_prev = travel_mm
        return self._gain * pedal_force_N(p, travel_mm) * (1.0 + 0.5 * p.pedal_hysteresis * z)


class BrakeCharacteristic:
    """The module's demand map: pedal travel [mm] and mc pressure [bar] -> demand [bar]."""

    def __init__(self, params: PlantParams) -> None:
        self.params = params
        p = params
        self._mc0 = mc_pressure_nominal_bar(p, p.char_dead_zone_mm)
        self._mc_span = mc_pressure_nominal_bar(p, p.char_full_travel_mm) - self._mc0
        self._inv_travel = 1.0 / (p.char_full_travel_mm - p.char_dead_zone_mm)
        self._inv_blend = 1.0 / (p.char_blend_hi_bar - p.char_blend_lo_bar)
        self.reset()

    def reset(self) -> None:
        """Return to rest (demand 0, no emergency)."""
        self.out = 0.0
        self.emergency = False
        self.hist = [0.0] * 10
        self.k = 0

    def raw(self, travel_mm: float, mc_bar: float) -> float:
        """Static (not rate-limited) demand in bar."""
        p = self.params
        x = (travel_mm - p.char_dead_zone_mm) * self._inv_travel
        if x <= 0.0:
            return 0.0
        ps = p.char_full_bar * x * x
        pm = p.char_full_bar * (mc_bar - self._mc0) / self._mc_span
        if pm < 0.0:
            pm = 0.0
        lam = (ps - p.char_blend_lo_bar) * self._inv_blend
        if lam <= 0.0:
            return ps
        if lam >= 1.0:
            return pm
        lam = lam * lam * (3.0 - 2.0 * lam)
        return (1.0 - lam) * ps + lam * pm

    def update(self, travel_mm: float, mc_bar: float, sample_time: float) -> float:
        """Take the sensed pedal travel [mm] and mc pressure [bar]; return the demand [bar]."""
        p = self.params
        j = self.k % 10
        rate = (travel_mm - self.hist[j]) / (10.0 * sample_time)
        self.hist[j] = travel_mm
        self.k += 1
        if rate > p.char_emergency_rate_mm_s:
            self.emergency = True
        elif rate < 0.0 or travel_mm < p.char_dead_zone_mm:
            self.emergency = False
        target = self.raw(travel_mm, mc_bar)
        step = p.char_rate_bar_s * sample_time
        d = target - self.out
        if self.emergency and d > 0.0:
            self.out = target
        else:
            self.out += step if d > step else (-step if d < -step else d)
        return self.out
