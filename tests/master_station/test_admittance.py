"""Admittance (eq. 9): equilibria, return to neutral, frames, workspace bound."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from master_station.admittance import Admittance, AdmittanceParams
from teleop.lie import rot_x

DT = 1e-3
P0 = np.array([0.0, 0.0, 0.6])


def run(adm, w, seconds):
    for _ in range(int(seconds / DT)):
        adm.step(w, DT)


def test_constant_force_settles_at_f_over_p_t():
    pr = AdmittanceParams()
    adm = Admittance(pr, P0, np.eye(3))
    f = np.array([1.5, -2.0, 0.8])
    run(adm, np.r_[f, 0, 0, 0], 5.0)
    np.testing.assert_allclose(adm.p_d - P0, f / np.array(pr.stiffness_t), atol=1e-6)
    assert np.linalg.norm(adm.v_d) < 1e-6
    np.testing.assert_allclose(adm.R_d, np.eye(3), atol=1e-12)  # a pure force does not rotate


def test_constant_torque_settles_at_sin_theta_equals_tau_over_p_r():
    """With R_0 = I and tau = tau u: e_R = sin(theta) u and R_d^T tau = tau u, so sin(theta) = tau / P_r."""
    pr = AdmittanceParams()
    adm = Admittance(pr, P0, np.eye(3))
    u = np.array([1.0, 2.0, -1.0]) / np.sqrt(6.0)
    tau = 0.4
    run(adm, np.r_[0, 0, 0, tau * u], 6.0)
    rv = pin.log3(adm.R_d)
    theta = np.linalg.norm(rv)
    assert np.sin(theta) == pytest.approx(tau / pr.stiffness_r[0], rel=1e-4)
    np.testing.assert_allclose(rv / theta, u, atol=1e-6)
    np.testing.assert_allclose(adm.p_d, P0, atol=1e-12)


def test_released_handle_returns_to_neutral_in_about_a_second_without_overshoot():
    adm = Admittance(AdmittanceParams(), P0, np.eye(3))
    adm.reset(P0 + np.array([0.1, 0.0, 0.0]), rot_x(0.4))
    dev, ang = [], []
    for _ in range(1500):
        adm.step(np.zeros(6), DT)
        dev.append(adm.p_d[0] - P0[0])
        ang.append(np.linalg.norm(pin.log3(adm.R_d)))
    dev, ang = np.array(dev), np.array(ang)
    assert abs(dev[999]) < 0.05 * 0.1 and ang[999] < 0.05 * 0.4  # within 5 % after 1 s
    assert abs(dev[499]) > 0.05 * 0.1  # but not instantly: it is a mass-spring-damper
    assert dev.min() > -0.01 * 0.1  # critically damped: no overshoot


def test_world_torque_rotates_about_the_world_axis_for_any_neutral_orientation():
    R0 = rot_x(np.pi / 2)
    adm = Admittance(AdmittanceParams(), P0, R0)
    run(adm, np.array([0, 0, 0, 0, 0, 0.3]), 4.0)
    rv_world = pin.log3(adm.R_d @ R0.T)  # rotation applied, seen in O
    assert np.linalg.norm(rv_world) > 0.1
    np.testing.assert_allclose(rv_world / np.linalg.norm(rv_world), [0, 0, 1], atol=1e-6)


def test_workspace_bound_holds_under_a_huge_wrench():
    pr = AdmittanceParams()
    adm = Admittance(pr, P0, np.eye(3))
    run(adm, np.array([500.0, 0, 0, 50.0, 0, 0]), 1.0)
    assert np.linalg.norm(adm.p_d - P0) <= pr.max_offset + 1e-12
    assert np.linalg.norm(pin.log3(adm.R_d)) <= pr.max_angle + 1e-9
    e = np.zeros(6)
    adm.deviation(e)
    np.testing.assert_allclose(e[:3], adm.p_d - P0)
