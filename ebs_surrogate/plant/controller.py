"""The brake module's production boost controller: pressure demand -> plunger command (1 kHz).

It is part of the reference plant (it closes the loop when :mod:`.generate` records data); the
controllers under test in the closed-loop harness are
:class:`ebs_surrogate.closedloop.controllers.BoostController` and its kin.

``plunger_cmd = V_total(p_ref) / A_p + kp e + I``, ``e = p_ref - p_meas`` [bar], clamped to the
stroke. Conditional integration: ``I`` integrates ``ki e`` only while ``|e|`` is below
``ctrl_int_band_bar`` and the output is not clamped in the direction the error pushes it.
"""

from __future__ import annotations

from .params import PlantParams, volume_demand_m3

__all__ = ["ModuleController"]


class ModuleController:
    """Discrete PI + volume feed-forward pressure controller (bar in, mm out)."""

    def __init__(self, params: PlantParams) -> None:
        self.params = params
        self._mm_per_m3 = 1e3 / params.area_m2
        self._stroke_mm = params.stroke_m * 1e3
        self.reset()

    def reset(self) -> None:
        """Clear the integrator."""
        self.integ = 0.0

    def feed_forward_mm(self, p_ref_bar: float) -> float:
        """Plunger travel [mm] that gives ``p_ref_bar`` in steady state."""
        return volume_demand_m3(self.params, p_ref_bar * 1e5) * self._mm_per_m3

    def update(self, p_ref_bar: float, p_meas_bar: float, sample_time: float) -> float:
        """Return the plunger command [mm] for this sample."""
        p = self.params
        e = p_ref_bar - p_meas_bar
        ff = self.feed_forward_mm(p_ref_bar)
        u = ff + p.ctrl_kp_mm_per_bar * e + self.integ
        hi = self._stroke_mm
        sat_hi = u >= hi
        sat_lo = u <= 0.0
        if abs(e) < p.ctrl_int_band_bar and not (sat_hi and e > 0.0) and not (sat_lo and e < 0.0):
            self.integ += p.ctrl_ki_mm_per_bar_s * e * sample_time
            u = ff + p.ctrl_kp_mm_per_bar * e + self.integ
        return hi if u > hi else (0.0 if u < 0.0 else u)
