"""Tests of the boost-controller design, discretisation and anti-windup."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from ebs_surrogate.closedloop.control_design import (
    NominalHydraulics,
    PIDesign,
    design_pi,
    linearised_plant,
)
from ebs_surrogate.closedloop.controllers import (
    BoostController,
    detuned_controller,
    make_controller,
    nominal_controller,
)
from ebs_surrogate.errors import ScenarioError


def test_nominal_hydraulics_is_the_plants_volume_demand():
    from ebs_surrogate.plant import PlantParams, volume_demand_m3

    hyd = NominalHydraulics()
    assert hyd.volume(100.0) == pytest.approx(5.55, abs=0.01)
    assert hyd.volume(200.0) == pytest.approx(7.16, abs=0.01)
    other = PlantParams(front_v_s_m3=1.2e-6, beta_Pa=0.9e9)
    assert NominalHydraulics(other).volume(80.0) == volume_demand_m3(other, 80e5) * 1e6
    p, h = 50.0, 1e-4
    fd = (hyd.volume(p + h) - hyd.volume(p - h)) / (2 * h)
    assert hyd.compliance(p) == pytest.approx(fd, rel=1e-6)
    assert hyd.stiffness(p) == pytest.approx(hyd.piston_area_cm2 / (10 * fd), rel=1e-6)
    assert hyd.plunger_position(0.0) == 0.0


def test_design_reaches_requested_crossover_with_margins():
    d = design_pi()
    assert d.crossover == pytest.approx(40.0, rel=1e-6)
    assert d.phase_margin > 60.0
    assert d.gain_margin_db > 10.0
    assert d.kp == pytest.approx(0.0254, abs=5e-4)
    assert d.ki == pytest.approx(2.03, abs=0.02)


def _bare(design: PIDesign, **kw) -> BoostController:
    """The controller with only its PI (or prefilter) path: no feed-forward, limits or clamp."""
    opts = dict(feedforward=False, rate_limit=math.inf, prefilter_tau=0.0,
                integration_window=math.inf, u_min=-1e9, u_max=1e9)
    opts.update(kw)
    return BoostController(design, **opts)


def test_pi_runs_the_c2d_tustin_discretisation_at_1ms():
    d = nominal_controller().design
    c = _bare(d)
    e = np.random.default_rng(0).normal(size=50)
    u = np.array([c.update(float(v), 0.0) for v in e])
    sysd = control.c2d(control.ss(d.transfer_function()), 1e-3, method="tustin")
    expected = control.forced_response(sysd, U=e).outputs
    np.testing.assert_allclose(u, expected, rtol=1e-12, atol=1e-12)
    # Tustin PI: u_k = u_{k-1} + (kp + ki dt/2) e_k - (kp - ki dt/2) e_{k-1}
    np.testing.assert_allclose(np.diff(u), (d.kp + d.ki * 5e-4) * e[1:] - (d.kp - d.ki * 5e-4)
                               * e[:-1], rtol=1e-9, atol=1e-12)


def test_prefilter_is_the_critically_damped_zoh_lag():
    tau = 0.010
    c = _bare(PIDesign(1.0, 0.0), prefilter_tau=tau)  # u = shaped reference - measurement
    u = np.array([c.update(10.0, 0.0) for _ in range(200)])
    pre = control.c2d(control.ss(control.tf([1.0], [tau**2, 2 * tau, 1.0])), 1e-3, method="zoh")
    expected = control.forced_response(pre, U=np.full(200, 10.0)).outputs
    np.testing.assert_allclose(u, expected, rtol=1e-9, atol=1e-12)
    assert np.all(np.diff(u) >= -1e-12) and u[-1] == pytest.approx(10.0, rel=1e-6)


@pytest.mark.parametrize("p_op", [5.0, 20.0, 50.0, 100.0, 200.0])
def test_closed_loop_stable_on_linearised_plant(p_op):
    c = nominal_controller()
    plant_d = control.c2d(linearised_plant(NominalHydraulics(), p_op), 1e-3, method="zoh")
    pi_d = control.c2d(control.ss(c.design.transfer_function()), c.sample_time, method="tustin")
    loop = control.feedback(control.tf(pi_d) * plant_d, 1)
    assert np.all(np.abs(loop.poles()) < 1.0)


def test_anti_windup_keeps_integrator_bounded_under_saturation():
    c = nominal_controller()
    states = []
    for _ in range(3000):
        u = c.update(250.0, 0.0)  # plant stuck at 0 bar: error 250 bar forever
        states.append(float(c.state[0]))
    assert u < c.u_max
    assert max(abs(s) for s in states) < 1.0
    assert states[-1] == states[500]  # frozen while |e| is beyond the integration window
    # Once the demand drops, the command leaves the clamp at once (no wound-up integrator).
    c2 = BoostController(design_pi(), integration_window=math.inf)
    for _ in range(3000):
        u2 = c2.update(250.0, 0.0)
    assert u2 == pytest.approx(c2.u_max)
    bounded = abs(float(c2.state[0]))
    for _ in range(500):
        c2.update(250.0, 0.0)
    assert abs(float(c2.state[0])) == pytest.approx(bounded)
    for _ in range(200):  # rate limit + prefilter bring the demand down within ~0.12 s
        u2 = c2.update(0.0, 0.0)
    assert u2 < c2.u_max


def test_reference_rate_limit_and_feedforward():
    c = BoostController(PIDesign(0.0, 0.0), prefilter_tau=0.0, rate_limit=1000.0)
    c.update(0.0, 0.0)
    hyd = c.hydraulics
    assert c.update(100.0, 0.0) == pytest.approx(hyd.plunger_position(1.0))
    for _ in range(200):
        u = c.update(100.0, 100.0)
    assert u == pytest.approx(hyd.plunger_position(100.0))


def test_detuned_has_lower_gains_and_no_feedforward():
    nom, det = nominal_controller(), detuned_controller()
    assert det.design.kp == pytest.approx(0.3 * nom.design.kp)
    assert not det.feedforward
    assert det.update(50.0, 50.0) == 0.0


def test_make_controller_unknown_name():
    assert make_controller("nominal").name == "nominal"
    with pytest.raises(ScenarioError, match="unknown controller `pid9`; known: nominal, detuned"):
        make_controller("pid9")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"sample_time": 0.0}, "`sample_time` must be positive"), ({"u_max": -1.0}, "`u_max`"),
     ({"rate_limit": 0.0}, "`rate_limit`"), ({"prefilter_tau": -1.0}, "`prefilter_tau`")],
)
def test_controller_rejects_bad_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BoostController(design_pi(), **kwargs)


def _matrix_reference(ctrl, refs, meas):
    """The controller law on python-control's c2d matrices in numpy (the design's own form)."""
    sysd = control.c2d(control.ss(ctrl.design.transfer_function()), ctrl.sample_time,
                       method="tustin")
    a, b = np.asarray(sysd.A), np.asarray(sysd.B)[:, 0]
    c, d = np.asarray(sysd.C)[0], float(np.asarray(sysd.D)[0, 0])
    tau = ctrl.prefilter_tau
    pre = control.c2d(control.ss(control.tf([1.0], [tau**2, 2 * tau, 1.0])), ctrl.sample_time,
                      "zoh")
    fa, fb = np.asarray(pre.A), np.asarray(pre.B)[:, 0]
    fc, fd = np.asarray(pre.C)[0], float(np.asarray(pre.D)[0, 0])
    x, xf, r_prev, out = np.zeros(a.shape[0]), None, None, []
    for r, p in zip(refs, meas, strict=True):
        if r_prev is None:
            r_prev = p
            xf = np.linalg.solve(np.eye(2) - fa, fb) * p
        step = ctrl.rate_limit * ctrl.sample_time
        r_l = r_prev + min(max(r - r_prev, -step), step)
        r_prev = r_l
        r_l, xf = float(fc @ xf) + fd * r_l, fa @ xf + fb * r_l
        e = r_l - p
        u_ff = ctrl.hydraulics.plunger_position(r_l) if ctrl.feedforward else 0.0
        u = u_ff + float(c @ x) + d * e
        x_next = a @ x + b * e
        delta = float(c @ (x_next - x))
        if abs(e) > ctrl.integration_window:
            x_next = x
        if u > ctrl.u_max:
            u, x_next = ctrl.u_max, (x if delta > 0 else x_next)
        elif u < ctrl.u_min:
            u, x_next = ctrl.u_min, (x if delta < 0 else x_next)
        x = x_next
        out.append(u)
    return np.array(out)


@pytest.mark.parametrize("make", [nominal_controller, detuned_controller])
def test_float_update_equals_python_control_matrices(make):
    """update() runs on floats; it equals the c2d matrices up to rounding (numpy's BLAS may
    fuse multiply-adds, plain floats do not)."""
    rng = np.random.default_rng(5)
    n = 3000
    refs = np.repeat(rng.uniform(0.0, 180.0, n // 300), 300)
    meas = np.clip(refs + rng.normal(0.0, 8.0, n), -5.0, None)
    ctrl = make()
    got = np.array([ctrl.update(float(r), float(m)) for r, m in zip(refs, meas, strict=True)])
    ref = _matrix_reference(make(), refs.tolist(), meas.tolist())
    assert np.allclose(got, ref, rtol=1e-11, atol=1e-12)


def test_held_demand_reuses_the_feedforward_bit_for_bit():
    """The nominal curve is evaluated once per distinct shaped reference; a map of another
    class is called every sample; the commands are the same bit for bit."""
    calls = []

    class Counted(NominalHydraulics):
        def plunger_position(self, p_bar: float) -> float:
            calls.append(p_bar)
            return super().plunger_position(p_bar)

    rng = np.random.default_rng(1)
    refs = np.repeat([0.0, 60.0, 20.0, 150.0], 1500)
    meas = refs + rng.normal(0.0, 0.5, refs.size)
    fast, counted = nominal_controller(), BoostController(design_pi(), hydraulics=Counted())
    u_fast = [fast.update(float(r), float(m)) for r, m in zip(refs, meas, strict=True)]
    u_counted = [counted.update(float(r), float(m)) for r, m in zip(refs, meas, strict=True)]
    assert len(calls) == refs.size
    assert len(set(calls)) < refs.size // 2  # the shaped reference settles on a held demand
    assert u_fast == u_counted
    fast.reset()
    assert [fast.update(float(r), float(m)) for r, m in zip(refs, meas, strict=True)] == u_fast
