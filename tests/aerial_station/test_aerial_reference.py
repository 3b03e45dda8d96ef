import numpy as np

from aerial_station.reference import DesiredState
from teleop.lie import exp_so3, rot_y


def test_reset_anchors_at_measured_pose_with_zero_twist():
    ds = DesiredState()
    ds.xi_d[:] = 1.0
    ds.dxi_d[:] = 2.0
    ds.reset(np.array([1.0, 2.0, 3.0]), rot_y(0.4))
    assert np.array_equal(ds.p_d, [1, 2, 3]) and np.allclose(ds.R_d, rot_y(0.4))
    assert np.all(ds.xi_d == 0) and np.all(ds.dxi_d == 0)


def test_constant_body_rate_integrates_on_so3():
    ds = DesiredState()
    R0 = rot_y(0.3)
    ds.reset(np.zeros(3), R0)
    Om = np.array([0.2, -0.5, 0.7])
    ds.xi_d[3:] = Om
    dt, n = 0.005, 400
    for _ in range(n):
        ds.step(np.zeros(6), dt)
    assert np.allclose(ds.R_d, R0 @ exp_so3(Om * dt * n), atol=1e-12)  # body-frame rate: right multiply
    assert np.allclose(ds.R_d.T @ ds.R_d, np.eye(3), atol=1e-12)


def test_constant_jerk_integration_converges_to_polynomial():
    ds = DesiredState()
    ds.reset(np.zeros(3), np.eye(3))
    j = np.array([1.0, -2.0, 0.5, 0, 0, 0])
    dt, n = 0.001, 2000
    for _ in range(n):
        ds.step(j, dt)
    t = dt * n
    assert np.allclose(ds.dxi_d[:3], j[:3] * t)
    assert np.allclose(ds.xi_d[:3], j[:3] * t**2 / 2, rtol=2e-3)
    assert np.allclose(ds.p_d, j[:3] * t**3 / 6, rtol=5e-3)


def test_world_velocity_moves_world_position_at_any_attitude():
    ds = DesiredState()
    ds.reset(np.zeros(3), rot_y(np.pi / 2))
    ds.xi_d[:3] = [1.0, 0, 0]
    ds.step(np.zeros(6), 0.1)
    assert np.allclose(ds.p_d, [0.1, 0, 0])
