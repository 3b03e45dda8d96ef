"""Arm model: pinocchio quantities are mutually consistent (eq. 7)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from master_station.arm_model import ArmModel
from master_station.joint_control import JointControlParams, JointPD


def test_dynamics_terms_reproduce_inverse_dynamics_and_mdot_identity():
    m = ArmModel()
    rng = np.random.default_rng(1)
    for _ in range(5):
        q, dq, ddq = rng.uniform(-1, 1, 7), rng.uniform(-2, 2, 7), rng.uniform(-3, 3, 7)
        m.update(q, dq)
        np.testing.assert_allclose(m.M, m.M.T, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(m.M) > 0)
        tau = pin.rnea(m.model, m.data, q, dq, ddq)
        np.testing.assert_allclose(m.M @ ddq + m.C @ dq + m.g, tau, atol=1e-9)
        # dM/dt = C + C^T (Christoffel factorisation, used by the observer)
        h = 1e-6
        Mp = pin.crba(m.model, m.model.createData(), q + h * dq)
        Mm = pin.crba(m.model, m.model.createData(), q - h * dq)
        np.testing.assert_allclose((Mp - Mm) / (2 * h), m.C + m.C.T, atol=1e-6)


def test_jacobian_matches_finite_difference_of_the_handle_pose():
    m = ArmModel()
    q = m.q_neutral + 0.1
    m.update_kinematics(q)
    J = m.J.copy()
    p, R = m.fk(q)
    h = 1e-6
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        p2, R2 = m.fk(q + dq)
        np.testing.assert_allclose((p2 - p) / h, J[:3, i], atol=1e-5)
        np.testing.assert_allclose(pin.log3(R2 @ R.T) / h, J[3:, i], atol=1e-5)  # world-aligned


def test_joint_pd_is_gravity_at_rest_and_within_limits():
    m = ArmModel()
    pd = JointPD(JointControlParams(), m.tau_max)
    q = m.q_neutral
    g = m.gravity(q).copy()
    np.testing.assert_allclose(pd.compute(q, np.zeros(7), q, np.zeros(7), g), g)
    tau = pd.compute(q, np.zeros(7), q + 3.0, np.zeros(7), g)
    assert np.all(np.abs(tau) <= m.tau_max + 1e-12) and np.all(pd.saturated)
