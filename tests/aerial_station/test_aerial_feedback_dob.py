import numpy as np
from aerial_plant import RigidBody

from aerial_station.dob import DobParams, WrenchObserver
from aerial_station.feedback import FeedbackFilter, FeedbackParams
from aerial_station.vehicle import VehicleParams
from teleop.lie import GRAVITY, rot_y

V = VehicleParams()


def G_of(R):
    G = np.zeros((6, 6))
    G[:3, :3] = V.mass * R.T
    G[3:, 3:] = V.J
    return G


def test_default_gains_are_the_papers():
    p = FeedbackParams()
    assert np.allclose(p.K1, [0.02, 0.02, 0.02, 0.01, 0.01, 0.01])
    assert np.allclose(p.K2, 5 * np.array(p.K1))


def test_saturation_feedback_opposes_the_blocked_command():
    """Saturation filter cut the +x jerk: a_2 = T_h (jerk_2 - jerk_nom) < 0 -> feedback -x, any attitude."""
    fb = FeedbackFilter()
    for R in (np.eye(3), rot_y(np.pi / 2)):
        out = fb.compute(G_of(R), R, np.zeros(6), np.zeros(6), np.array([100.0, 0, 0, 0, 0, 0]),
                         np.array([400.0, 0, 0, 0, 0, 0]))
        assert out.saturation_world[0] < 0 and np.allclose(out.saturation_world[1:], 0, atol=1e-12)
        assert np.allclose(out.saturation_world[0], 0.1 * V.mass * 0.005 * (100 - 400))
        assert np.allclose(out.total_world, out.interaction_world + out.saturation_world)
        assert np.allclose(out.total_body[:3], R.T @ out.total_world[:3])


def test_torque_feedback_is_rotated_to_world():
    fb = FeedbackFilter()
    R = rot_y(np.pi / 2)
    out = fb.compute(G_of(R), R, np.array([0, 0, 0, 0.1, 0, 0]), np.zeros(6), np.zeros(6), np.zeros(6))
    assert np.allclose(out.interaction_world[3:], R @ out.interaction_body[3:])
    assert out.interaction_body[3] > 0


def test_dob_estimates_external_force_and_torque():
    obs = WrenchObserver(V, DobParams(bias_window=0.0))
    rb = RigidBody(V.mass, V.inertia, R=rot_y(0.5))
    rb.f_ext = np.array([2.0, -1.0, 0.5])
    rb.tau_ext = np.array([0.05, 0.0, -0.03])
    # applied wrench balances gravity, the torque and part of the force: the vehicle drifts, not turns
    w = np.concatenate([rb.R.T @ (np.array([0, 0, V.mass * GRAVITY]) - 0.8 * rb.f_ext), -rb.tau_ext])
    dt = 0.005
    for _ in range(300):
        obs.update(rb.v, rb.R, rb.Om, w, dt)
        for _ in range(5):
            rb.step(w, dt / 5)
    assert np.allclose(obs.f_hat, rb.f_ext, atol=0.01)
    assert np.allclose(obs.tau_hat, rb.tau_ext, atol=0.001)
    gain = np.array(obs.params.gain)  # no hover average (bias_window = 0): feedback = gain * estimate
    assert np.allclose(obs.feedback_world[:3], gain[:3] * rb.f_ext, atol=0.01)
    assert np.allclose(obs.feedback_world[3:], gain[3:] * (rb.R @ rb.tau_ext), atol=0.002)
