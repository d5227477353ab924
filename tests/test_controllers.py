"""Tests of the boost-controller design, discretisation and anti-windup."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from ebs_surrogate.controllers import (
    BoostController,
    NominalHydraulics,
    PIDesign,
    design_pi,
    detuned_controller,
    linearised_plant,
    make_controller,
    nominal_controller,
)
from ebs_surrogate.errors import ScenarioError


def test_nominal_hydraulics_matches_plant_md():
    hyd = NominalHydraulics()
    assert hyd.volume(100.0) == pytest.approx(5.6, abs=0.1)
    assert hyd.volume(200.0) == pytest.approx(7.3, abs=0.15)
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
    assert d.kp == pytest.approx(0.0261, abs=5e-4)
    assert d.ki == pytest.approx(2.09, abs=0.02)


def test_c2d_at_1ms_tustin_matrices():
    c = nominal_controller()
    sysd = c.discrete
    assert sysd.dt == pytest.approx(1e-3)
    d = c.design
    np.testing.assert_allclose(sysd.A, [[1.0]])
    assert float(sysd.C[0, 0] * sysd.B[0, 0]) == pytest.approx(d.ki * 1e-3)
    assert float(sysd.D[0, 0]) == pytest.approx(d.kp + d.ki * 1e-3 / 2)


def test_discrete_poles_inside_or_on_unit_circle():
    c = nominal_controller()
    assert np.all(np.abs(c.discrete.poles()) <= 1.0 + 1e-12)  # PI: integrator on the circle
    assert np.all(np.abs(c.prefilter.poles()) < 1.0)


@pytest.mark.parametrize("p_op", [5.0, 20.0, 50.0, 100.0, 200.0])
def test_closed_loop_stable_on_linearised_plant(p_op):
    c = nominal_controller()
    plant_d = control.c2d(linearised_plant(NominalHydraulics(), p_op), 1e-3, method="zoh")
    loop = control.feedback(control.tf(c.discrete) * plant_d, 1)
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
    [({"dt": 0.0}, "`dt` must be positive"), ({"u_max": -1.0}, "`u_max`"),
     ({"rate_limit": 0.0}, "`rate_limit`"), ({"prefilter_tau": -1.0}, "`prefilter_tau`")],
)
def test_controller_rejects_bad_options(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BoostController(design_pi(), **kwargs)
