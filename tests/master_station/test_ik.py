"""DLS IK with null-space projection: reaches reachable poses, respects joint limits on unreachable ones."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from master_station.arm_model import ArmModel
from master_station.ik import DlsIK, IKParams


def _random_postures(model, n, seed=3):
    rng = np.random.default_rng(seed)
    mid = model.q_neutral
    half = 0.5 * (model.q_upper - model.q_lower)
    out = []
    while len(out) < n:
        q = mid + rng.uniform(-0.4, 0.4, 7) * half
        if np.all(q > model.q_lower + 0.2) and np.all(q < model.q_upper - 0.2):
            out.append(q)
    return out


def test_reaches_reachable_poses_to_1_mm_and_half_a_degree():
    model = ArmModel()
    ik = DlsIK(model, IKParams())
    for q_true in _random_postures(model, 8):
        p, R = model.fk(q_true)
        q, ok = ik.solve(p, R, q_init=model.q_neutral)
        p_ik, R_ik = model.fk(q)
        assert ok
        assert np.linalg.norm(p_ik - p) < 1e-3
        assert np.degrees(np.linalg.norm(pin.log3(R_ik.T @ R))) < 0.5
        assert np.all(q >= model.q_lower) and np.all(q <= model.q_upper)


def test_unreachable_targets_stay_within_joint_limits():
    model = ArmModel()
    ik = DlsIK(model, IKParams())
    p0, R0 = model.fk(model.q_neutral)
    for p in ([1.5, 0.0, 0.5], [0.0, 0.0, -1.0], [0.0, 0.0, 0.02]):
        q, ok = ik.solve(np.array(p), R0 @ pin.exp3(np.array([0.0, 2.5, 0.0])), q_init=model.q_neutral)
        assert not ok
        assert np.all(np.isfinite(q))
        assert np.all(q >= model.q_lower) and np.all(q <= model.q_upper)


def test_null_space_keeps_the_comfortable_posture_at_the_neutral_pose():
    """Target = the neutral handle pose: the redundant DoF settles at the comfortable posture."""
    model = ArmModel()
    ik = DlsIK(model, IKParams())
    p0, R0 = model.fk(model.q_neutral)
    q_start = model.q_neutral + np.array([0.3, 0.0, -0.3, 0.0, 0.2, 0.0, 0.0])
    ik.reset(q_start)
    for _ in range(3000):
        ik.iterate(p0, R0)
    p, R = model.fk(ik.q)
    assert np.linalg.norm(p - p0) < 1e-4
    assert np.linalg.norm(ik.q - model.q_neutral) < 0.05 * np.linalg.norm(q_start - model.q_neutral)


def test_joint_limit_avoidance_pushes_out_of_the_margin_band():
    model = ArmModel()
    pr = IKParams()
    ik = DlsIK(model, pr)
    q_start = model.q_neutral.copy()
    q_start[2] = model.q_upper[2] - 0.02  # joint 3 (redundant shoulder roll) deep in its band
    p, R = model.fk(q_start)
    ik.reset(q_start)
    for _ in range(500):
        ik.iterate(p, R)
    assert ik.q[2] < model.q_upper[2] - pr.limit_margin + 0.02
    p_ik, _ = model.fk(ik.q)
    assert np.linalg.norm(p_ik - p) < 1e-3  # without giving up the task


def test_barrier_fast_path_equals_the_two_sided_formula():
    """The iteration's joint-limit barrier (skipped outside the bands, clip form inside) equals
    k_lim (max(lo_band - q, 0) - max(q - hi_band, 0)) exactly."""
    model = ArmModel()
    pr = IKParams()
    fast, ref = DlsIK(model, pr), DlsIK(model, pr)
    ref._band_ok = False  # the original two-sided expression
    rng = np.random.default_rng(5)
    p0, R0 = model.fk(model.q_neutral)
    m = pr.limit_margin
    in_band = 0
    for _ in range(30):
        q = rng.uniform(model.q_lower, model.q_upper)
        near = rng.random(model.nv) < 0.5  # about half the joints inside a band, so the barrier acts
        lo_side = rng.random(model.nv) < 0.5
        q = np.where(near & lo_side, model.q_lower + rng.uniform(0, m, model.nv), q)
        q = np.where(near & ~lo_side, model.q_upper - rng.uniform(0, m, model.nv), q)
        in_band += bool(np.any((q < fast.lo_band) | (q > fast.hi_band)))
        fast.reset(q)
        ref.reset(q)
        np.testing.assert_array_equal(fast.iterate(p0, R0), ref.iterate(p0, R0))
    assert in_band >= 25


def test_one_iteration_is_the_textbook_dls_step_with_null_space_projection():
    """The stacked least-squares step equals dq = J# (k e) + (I - J# J) z, J# = J^T (J J^T + lambda^2 I)^-1,
    with e = [p_des - p; R log(R^T R_des)] and z the posture pull (no joint near its band here)."""
    model = ArmModel()
    pr = IKParams(max_step=10.0)  # no step bound, so the raw step is visible
    ik = DlsIK(model, pr)
    rng = np.random.default_rng(11)
    for _ in range(5):
        q0 = model.q_neutral + rng.uniform(-0.3, 0.3, 7)
        p_des, R_des = model.fk(model.q_neutral + rng.uniform(-0.2, 0.2, 7))
        model.update_kinematics(q0)
        J, p, R = model.J.copy(), model.p_ee.copy(), model.R_ee.copy()
        e = np.r_[p_des - p, R @ pin.log3(R.T @ R_des)]
        Jp = J.T @ np.linalg.inv(J @ J.T + pr.damping**2 * np.eye(6))
        z = pr.posture_gain * (ik.q_comfort - q0)
        dq = Jp @ (pr.gain * e) + (np.eye(7) - Jp @ J) @ z
        ik.reset(q0)
        np.testing.assert_allclose(ik.iterate(p_des, R_des) - q0, dq, atol=1e-12)
