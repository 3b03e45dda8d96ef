"""Simulated leader arm: gravity compensation, J^T f, determinism, limits, protocol."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from master_station.arm_model import ArmModel
from sim_backend.master_arm_sim import MasterArmSim, MasterArmSimParams
from sim_backend.operator import OperatorHand
from teleop.protocols import MasterDevice

EXACT = dict(encoder_counts=0, dq_noise=0.0, q_noise=0.0)
Q1 = (0.4, 0.5, -0.3, -1.5, 0.2, 0.9, 0.1)


def test_implements_master_device():
    assert isinstance(MasterArmSim(), MasterDevice)


def test_model_gravity_compensation_holds_the_arm_still():
    sim = MasterArmSim(MasterArmSimParams(q0=Q1, **EXACT))
    model = ArmModel()
    q0 = sim.q.copy()
    for _ in range(2000):
        js = sim.read_state()
        sim.write_torque(model.gravity(js.q))
        sim.step()
    np.testing.assert_allclose(sim.q, q0, atol=1e-9)
    assert np.max(np.abs(sim.dq)) < 1e-9


def test_without_compensation_the_arm_falls():
    sim = MasterArmSim(MasterArmSimParams(q0=Q1, **EXACT))
    for _ in range(200):
        sim.step()
    assert np.linalg.norm(sim.q - np.array(Q1)) > 0.01


def test_hand_force_enters_as_j_transpose_f_and_matches_pinocchio_external_forces():
    f = np.array([1.0, -2.0, 0.5])
    tq = np.array([0.05, 0.0, -0.1])
    sim = MasterArmSim(MasterArmSimParams(q0=Q1, **EXACT), hand=OperatorHand.constant_wrench(f, tq))
    m, d = sim.model, sim.model.createData()
    q, dq = sim.q.copy(), sim.dq.copy()
    fid = m.getFrameId("handle")
    J = pin.computeFrameJacobian(m, d, q, fid, pin.LOCAL_WORLD_ALIGNED)
    sim.step()
    np.testing.assert_allclose(sim.tau_ext, J.T @ np.r_[f, tq], atol=1e-12)
    # independent route: the same wrench as a spatial force on joint 7 through aba's f_ext
    pin.framesForwardKinematics(m, d, q)
    p = d.oMf[fid].translation
    f_world = pin.Force(f, tq + np.cross(p, f))  # about the world origin
    fext = [pin.Force.Zero() for _ in range(m.njoints)]
    jid = m.frames[fid].parentJoint
    fext[jid] = d.oMi[jid].actInv(f_world)
    tau_f = -sim.b * dq - sim.fc * np.tanh(dq / sim.params.friction_eps)
    ddq = pin.aba(m, d, q, dq, tau_f, fext)
    np.testing.assert_allclose(sim.dq, 1e-3 * ddq, atol=1e-9)


def test_same_seed_same_trajectory_different_seed_different_measurements():
    def run(seed):
        sim = MasterArmSim(MasterArmSimParams(seed=seed, q_noise=1e-4), hand=OperatorHand.constant_wrench((1, 0, 0)))
        model = ArmModel()
        qs = []
        for _ in range(300):
            js = sim.read_state()
            sim.write_torque(model.gravity(js.q))
            sim.step()
            qs.append(js.q)
        return np.array(qs), sim.q.copy()

    a, qa = run(7)
    b, qb = run(7)
    c, _ = run(8)
    assert np.array_equal(a, b) and np.array_equal(qa, qb)
    assert not np.array_equal(a, c)


def test_torque_limits_clip_and_count_and_bad_commands_are_zeroed():
    sim = MasterArmSim(MasterArmSimParams(**EXACT))
    sim.write_torque(np.full(7, 100.0))
    sim.step()
    np.testing.assert_allclose(sim.tau_app, sim.tau_max)
    assert sim.clip_count == 1
    np.testing.assert_allclose(sim.read_state().tau, sim.tau_max)
    sim.write_torque(np.full(7, np.nan))
    assert np.all(sim.tau_cmd == 0.0)
    sim.write_torque(np.ones(3))
    assert np.all(sim.tau_cmd == 0.0)


def test_encoder_quantisation_and_joint_stops():
    sim = MasterArmSim(MasterArmSimParams(encoder_counts=4096, dq_noise=0.0))
    res = 2 * np.pi / 4096
    q = sim.read_state().q
    np.testing.assert_allclose(q / res, np.round(q / res), atol=1e-9)
    assert np.all(np.abs(q - sim.q) <= res / 2 + 1e-12)
    sim.write_torque(np.array([0, 0, 0, 0, 0, 0, 1.5]))  # spin the last joint into its stop
    for _ in range(3000):
        sim.step()
    assert sim.q[6] <= sim.arm.q_upper[6] + 1e-12


def test_fault_injection_and_safe_stop():
    sim = MasterArmSim()
    sim.write_torque(np.ones(7))
    sim.safe_stop()
    assert np.all(sim.tau_cmd == 0.0)
    sim.inject_fault("bus off")
    js = sim.read_state()
    assert not js.healthy and js.fault == "bus off"
