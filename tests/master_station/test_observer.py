"""Momentum observer (eq. 8): no drift untouched, converges to a known hand wrench."""

from __future__ import annotations

import numpy as np
import pytest

from master_station.arm_model import ArmModel
from master_station.joint_control import JointControlParams, JointPD
from master_station.observer import MomentumObserver, ObserverParams
from sim_backend.master_arm_sim import MasterArmSim, MasterArmSimParams
from sim_backend.operator import OperatorHand

DT = 1e-3


def test_no_touch_no_drift_for_60_s(make_loop):
    """Untouched arm under the full master loop, 60 s of simulated time, with encoder noise.

    Bound: the noise floor is the momentum difference of the 5 mrad/s velocity noise, low-passed
    by K_E dt = 0.04 and mapped through (J^T)^# (gain <= 1/sigma_min ~ 6 1/m): ~0.1 N rms, so
    0.6 N / 0.06 N m peak and 0.03 N mean. Friction cannot bias it: the nominal friction is
    modelled and the arm is at rest (tanh(0) = 0). A drifting (integrating) observer would exceed
    these bounds within seconds.
    """
    loop = make_loop()
    peak = np.zeros(2)
    total, count = np.zeros(6), 0

    def record(lp):
        nonlocal total, count
        if lp.sim.t > 0.5:
            w = lp.out.w_ext_hat
            peak[0] = max(peak[0], np.linalg.norm(w[:3]))
            peak[1] = max(peak[1], np.linalg.norm(w[3:]))
            total += w
            count += 1

    loop.run(60.0, engage=True, record=record)
    assert loop.out.state == "engaged"
    assert peak[0] < 0.6 and peak[1] < 0.06
    mean = total / count
    assert np.linalg.norm(mean[:3]) < 0.03 and np.linalg.norm(mean[3:]) < 0.003
    assert np.linalg.norm(loop.handle_offset()) < 0.005  # and the handle did not wander


POSTURES = [
    (0.0, 0.7, 0.0, -1.8, 0.0, 1.1, 0.0),  # neutral
    (0.6, 0.3, -0.5, -1.2, 0.4, 0.8, -0.3),
    (-0.8, 1.0, 0.7, -2.1, -0.6, 1.4, 0.9),
]
WRENCH = np.array([2.0, -1.0, 1.5, 0.05, -0.08, 0.1])  # hand wrench, W-aligned at the handle [N, N m]


def _hold_posture_with_hand(q0, wrench, seconds, noise=True):
    """Arm held at q0 by PD + gravity compensation (no admittance) while the hand applies `wrench`."""
    sim = MasterArmSim(
        MasterArmSimParams(q0=q0, dq_noise=0.005 if noise else 0.0, encoder_counts=4096 if noise else 0),
        hand=OperatorHand.constant_wrench(wrench[:3], wrench[3:]),
    )
    model = ArmModel()
    obs = MomentumObserver(model, ObserverParams(), DT)
    pd = JointPD(JointControlParams(ext_comp=0.0), model.tau_max)
    q_des, zero = np.array(q0), np.zeros(7)
    history = []
    for _ in range(int(seconds / DT)):
        js = sim.read_state()
        model.update(js.q, js.dq)
        history.append(obs.update(js.dq, js.tau).copy())
        sim.write_torque(pd.compute(js.q, js.dq, q_des, zero, model.g))
        sim.step()
    return np.array(history), sim, obs


@pytest.mark.parametrize("q0", POSTURES)
def test_converges_to_known_hand_wrench(q0):
    """After 40 observer time constants the estimate equals the applied wrench.

    Tolerance 0.1 N + 3 % (force), 0.01 N m + 5 % (torque), averaged over the last 0.2 s: the
    damped pseudo-inverse biases by ~(lambda / sigma_min)^2 < 1 %, the rest is the noise floor
    above; joint friction is zero once the arm has settled against the PD.
    """
    hist, _, _ = _hold_posture_with_hand(q0, WRENCH, 1.0)
    w_hat = hist[-200:].mean(axis=0)
    assert np.linalg.norm(w_hat[:3] - WRENCH[:3]) < 0.1 + 0.03 * np.linalg.norm(WRENCH[:3])
    assert np.linalg.norm(w_hat[3:] - WRENCH[3:]) < 0.01 + 0.05 * np.linalg.norm(WRENCH[3:])


def test_residual_is_first_order_with_bandwidth_k_e():
    """dr/dt = K_E (tau_ext - r): after one time constant 1/K_E, r covers 1 - 1/e of a force step."""
    q0 = POSTURES[0]
    hist, sim, obs = _hold_posture_with_hand(q0, WRENCH, 0.2, noise=False)
    k_e = ObserverParams().k_e[0]
    n_tau = int(round(1.0 / k_e / DT))  # samples in one time constant (the hand acts from t = 0)
    ratio = np.dot(hist[n_tau + 1, :3], WRENCH[:3]) / np.dot(WRENCH[:3], WRENCH[:3])
    assert ratio == pytest.approx(1.0 - np.exp(-1.0), abs=0.06)
    # and noise-free, the converged residual equals J^T w exactly up to the model/plant step lag
    np.testing.assert_allclose(obs.r, sim.tau_ext, atol=2e-3)


def test_wrench_bounded_near_singularity():
    """Stretched-out arm (rank-deficient J): the damped inverse keeps the estimate finite and clamped."""
    model = ArmModel()
    params = ObserverParams()
    obs = MomentumObserver(model, params, DT)
    q = np.zeros(7)  # straight up: singular
    model.update(q, np.zeros(7))
    obs.update(np.zeros(7), model.g)
    obs.r[:] = 1.0  # a residual that no wrench explains
    model.update(q, np.zeros(7))
    w = obs.update(np.zeros(7), model.g)
    assert np.all(np.isfinite(w))
    assert np.linalg.norm(w[:3]) <= params.force_max + 1e-9
    assert np.linalg.norm(w[3:]) <= params.torque_max + 1e-9


def _jittered_run(use_measured_dt: bool) -> float:
    rng = np.random.default_rng(4)
    sim = MasterArmSim(
        MasterArmSimParams(dq_noise=0.0, encoder_counts=0), hand=OperatorHand.constant_wrench(WRENCH[:3])
    )
    model = ArmModel()
    obs = MomentumObserver(model, ObserverParams(), DT)
    pd = JointPD(JointControlParams(ext_comp=0.0), model.tau_max)
    q0, t_prev, errs = np.array(POSTURES[0]), None, []
    for k in range(1500):
        js = sim.read_state()
        model.update(js.q, js.dq)
        dt = None if (t_prev is None or not use_measured_dt) else js.t - t_prev
        w = obs.update(js.dq, js.tau, dt)
        t_prev = js.t
        s, c = np.sin(4 * np.pi * js.t), np.cos(4 * np.pi * js.t)
        q_des = q0 + 0.3 * s * np.array([1, 0, 0, 1, 0, 1, 0])  # swing: the momentum keeps changing
        dq_des = 0.3 * 4 * np.pi * c * np.array([1, 0, 0, 1, 0, 1, 0])
        sim.write_torque(pd.compute(js.q, js.dq, q_des, dq_des, model.g))
        sim.step(rng.uniform(0.5e-3, 1.5e-3))
        if k > 300:
            errs.append(np.linalg.norm(w[:3] - WRENCH[:3]))
    return float(np.max(errs))


def test_jittered_sampling_uses_the_measured_period():
    """Sample periods drawn from 0.5-1.5 ms (a loaded real-time loop) while the arm swings under a
    hand force: with the measured dt the estimate tracks the hand; dividing the momentum difference
    by the nominal dt instead mis-scales dp/dt by up to 50 % and the estimate is visibly worse."""
    err_measured = _jittered_run(True)
    err_nominal = _jittered_run(False)
    assert err_measured < 0.5
    assert err_nominal > 2.0 * err_measured
