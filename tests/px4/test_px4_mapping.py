"""NED/FRD <-> W/FLU conversions and PX4 field mapping: round trips both ways, 90 deg pitch, wire format."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from aerial_station.backends import px4_mapping as mp  # noqa: E402
from aerial_station.backends.px4_mavlink import _SetAttitudeTargetExt  # noqa: E402
from teleop.lie import exp_so3, rot_x, rot_y, rot_z  # noqa: E402

RNG = np.random.default_rng(7)


def random_R():
    return exp_so3(RNG.uniform(-math.pi, math.pi, 3) * 0.9)


def test_vector_conversions_are_the_fixed_flip_and_involutions():
    v = np.array([1.0, 2.0, 3.0])
    assert np.allclose(mp.world_to_ned(v), [1.0, -2.0, -3.0])  # left -> -east, up -> -down
    assert np.allclose(mp.flu_to_frd(v), [1.0, -2.0, -3.0])
    for _ in range(20):
        x = RNG.normal(size=3)
        assert np.allclose(mp.ned_to_world(mp.world_to_ned(x)), x)
        assert np.allclose(mp.frd_to_flu(mp.flu_to_frd(x)), x)


def test_identity_attitude_is_identity_quaternion_in_ned_frd():
    assert np.allclose(mp.quat_ned_frd_from_R_world_body(np.eye(3)), [1, 0, 0, 0])


def test_yaw_left_in_world_is_negative_yaw_in_ned():
    q = mp.quat_ned_frd_from_R_world_body(rot_z(math.radians(30)))  # nose 30 deg to the left (CCW from above)
    R_ned = mp.R_world_body_to_ned_frd(rot_z(math.radians(30)))
    assert math.isclose(math.degrees(math.atan2(R_ned[1, 0], R_ned[0, 0])), -30.0, abs_tol=1e-9)
    assert np.allclose(q, [math.cos(math.radians(15)), 0, 0, -math.sin(math.radians(15))])


@pytest.mark.parametrize("R", [np.eye(3), rot_y(math.pi / 2), rot_y(-math.pi / 2), rot_x(math.pi / 2),
                               rot_z(math.pi) @ rot_y(math.pi / 2)] + [random_R() for _ in range(10)])
def test_quaternion_round_trip_including_90_deg_pitch(R):
    q = mp.quat_ned_frd_from_R_world_body(R)
    assert math.isclose(float(np.linalg.norm(q)), 1.0, abs_tol=1e-12)
    assert np.allclose(mp.R_world_body_from_quat_ned_frd(q), R, atol=1e-12)


def test_nose_up_90_deg_pitch_points_body_x_up_in_both_conventions():
    R = rot_y(-math.pi / 2)  # FLU: rotating about +y (left) by -90 deg lifts the nose
    assert np.allclose(R @ [1, 0, 0], [0, 0, 1], atol=1e-12)
    R_ned = mp.R_world_body_to_ned_frd(R)
    assert np.allclose(R_ned @ [1, 0, 0], [0, 0, -1], atol=1e-12)  # NED: body x points to -down = up


@pytest.mark.parametrize("R", [np.eye(3), rot_y(-math.pi / 2), random_R(), random_R()])
def test_odometry_round_trip_pose_and_twist(R):
    p, v, w = RNG.normal(size=3), RNG.normal(size=3), RNG.normal(size=3)
    f = mp.odometry_fields(p, v, R, w)
    assert f["frame_id"] == mp.MAV_FRAME_LOCAL_NED and f["child_frame_id"] == mp.MAV_FRAME_BODY_FRD
    od = mp.odometry_from_fields(123, f["child_frame_id"], (f["x"], f["y"], f["z"]), f["q"],
                                 (f["vx"], f["vy"], f["vz"]),
                                 (f["rollspeed"], f["pitchspeed"], f["yawspeed"]))
    assert np.allclose(od.p_world, p) and np.allclose(od.v_world, v)
    assert np.allclose(od.R_world_body, R) and np.allclose(od.omega_body, w)
    # the same velocity given in LOCAL_NED (not body) also comes back right
    od2 = mp.odometry_from_fields(0, mp.MAV_FRAME_LOCAL_NED, (0, 0, 0), f["q"], mp.world_to_ned(v), (0, 0, 0))
    assert np.allclose(od2.v_world, v)


def test_climbing_at_90_deg_pitch_is_forward_in_body_frd():
    R = rot_y(-math.pi / 2)  # nose up
    f = mp.odometry_fields(np.zeros(3), np.array([0.0, 0.0, 2.0]), R, np.zeros(3))
    assert np.allclose([f["vx"], f["vy"], f["vz"]], [2.0, 0.0, 0.0], atol=1e-12)


def test_invalid_quaternion_raises():
    with pytest.raises(ValueError):
        mp.R_world_body_from_quat_ned_frd([0, 0, 0, 0])
    with pytest.raises(ValueError):
        mp.R_world_body_from_quat_ned_frd([math.nan, 0, 0, 1])


def test_custom_mode_encoding():
    assert mp.encode_custom_mode(mp.MAIN_OFFBOARD) == 6 << 16 == 393216
    assert mp.decode_custom_mode(mp.encode_custom_mode(mp.MAIN_AUTO, mp.SUB_AUTO_LAND)) == (4, 6)
    assert mp.mode_name(4, 3) == "AUTO.LOITER" and mp.mode_name(6) == "OFFBOARD"
    assert mp.is_armed(128 | 1) and not mp.is_armed(1)


def test_thrust_body_normalisation_and_inverse():
    f = np.array([3.0, -6.0, 30.0])  # FLU [N]
    tb = mp.thrust_body_frd(f, 60.0)
    assert np.allclose(tb, [0.05, 0.1, -0.5])  # hover thrust points to -z in FRD
    assert np.allclose(mp.force_body_flu(tb, 60.0), f)
    assert np.all(np.abs(mp.thrust_body_frd(np.array([0, 0, 1e3]), 60.0)) <= 1.0)


def test_set_attitude_target_thrust_body_extension_survives_the_wire():
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
    q = list(mp.quat_ned_frd_from_R_world_body(rot_y(-math.pi / 2)))
    msg = _SetAttitudeTargetExt(10, 1, 1, mp.TYPEMASK_BODY_RATES_IGNORE | mp.TYPEMASK_THRUST_BODY_SET, q,
                                0.0, 0.0, 0.0, 0.5, thrust_body=(0.25, 0.0, -0.5))
    buf = msg.pack(tx)
    rx = mavlink2.MAVLink(None)
    m = rx.parse_buffer(buf)[0]
    assert m.get_type() == "SET_ATTITUDE_TARGET" and m.type_mask & mp.TYPEMASK_THRUST_BODY_SET
    assert np.allclose(m.q, q, atol=1e-6)
    assert np.allclose(mp.thrust_body_from_msgbuf(m.get_msgbuf()), [0.25, 0.0, -0.5])
    # a sender without the extension decodes as zeros, not garbage
    plain = mavlink2.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5).pack(tx)
    assert np.allclose(mp.thrust_body_from_msgbuf(rx.parse_buffer(plain)[0].get_msgbuf()), 0.0)


def test_actuator_controls_normalisation():
    assert np.allclose(mp.rotor_controls(np.array([0.0, 5.0, 10.0, 20.0, -1.0, 2.5]), 10.0),
                       [0, 0.5, 1, 1, 0, 0.25])
    assert np.allclose(mp.tilt_controls(np.array([math.pi / 4, -math.pi]), math.pi / 2), [0.5, -1.0])
    assert mp.pad8([1, 2]) == [1.0, 2.0, 0, 0, 0, 0, 0, 0]


def test_timesync_offset():
    # remote clock = local + 5 s, symmetric 2 ms round trip
    offset, rtt = mp.timesync_offset_ns(1_000_000_000, 6_001_000_000, 1_002_000_000)
    assert offset == 5_000_000_000 and rtt == 2_000_000
