"""Pure PX4 <-> omniteleop mapping: frames, quaternions, custom_mode, setpoint fields. No I/O.

Frames. Our world W is x forward, y left, z up; body B1 is FLU. PX4 uses local NED and body FRD.
Both conversions are the same fixed rotation by pi about x: S = diag(1, -1, -1), so
``p_ned = S p_world``, ``v_frd = S v_flu`` and ``R_ned_frd = S R_world_body S``. S is its own
inverse, so every function here is its own inverse too (the tests check round trips both ways).

This is the only place the project converts frames for PX4; the backend and the emulator call it.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from teleop.lie import R_from_quat, quat_from_R

S_FLIP = np.diag([1.0, -1.0, -1.0])  # W <-> NED and FLU <-> FRD

# PX4 custom_mode layout (px4_custom_mode.h): main mode in bits 16-23, sub mode in bits 24-31.
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO = 1, 2, 3, 4
MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 5, 6, 7
SUB_AUTO_READY, SUB_AUTO_TAKEOFF, SUB_AUTO_LOITER = 1, 2, 3
SUB_AUTO_MISSION, SUB_AUTO_RTL, SUB_AUTO_LAND = 4, 5, 6
MAIN_MODE_NAMES = {
    MAIN_MANUAL: "MANUAL", MAIN_ALTCTL: "ALTCTL", MAIN_POSCTL: "POSCTL", MAIN_AUTO: "AUTO",
    MAIN_ACRO: "ACRO", MAIN_OFFBOARD: "OFFBOARD", MAIN_STABILIZED: "STABILIZED",
}
AUTO_SUB_NAMES = {
    SUB_AUTO_READY: "READY", SUB_AUTO_TAKEOFF: "TAKEOFF", SUB_AUTO_LOITER: "LOITER",
    SUB_AUTO_MISSION: "MISSION", SUB_AUTO_RTL: "RTL", SUB_AUTO_LAND: "LAND",
}
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128

# SET_ATTITUDE_TARGET: upstream common.xml carries thrust_body[3] as a MAVLink 2 extension and the
# type_mask bit THRUST_BODY_SET (32). The pymavlink dialect installed here predates both, so the
# extension bytes are appended / read here by hand (extensions are not part of CRC_EXTRA).
TYPEMASK_BODY_RATES_IGNORE = 1 | 2 | 4
TYPEMASK_THRUST_BODY_SET = 32
TYPEMASK_THROTTLE_IGNORE = 64
TYPEMASK_ATTITUDE_IGNORE = 128
SET_ATTITUDE_TARGET_BASE_LEN = 39  # bytes of the base payload (uint32 + 8 floats + 3 uint8)
_THRUST_BODY = struct.Struct("<3f")


def encode_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    return ((int(main_mode) & 0xFF) << 16) | ((int(sub_mode) & 0xFF) << 24)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """custom_mode -> (main_mode, sub_mode)."""
    return (int(custom_mode) >> 16) & 0xFF, (int(custom_mode) >> 24) & 0xFF


def mode_name(main_mode: int, sub_mode: int = 0) -> str:
    name = MAIN_MODE_NAMES.get(main_mode, f"MODE{main_mode}")
    if main_mode == MAIN_AUTO:
        return f"{name}.{AUTO_SUB_NAMES.get(sub_mode, sub_mode)}"
    return name


def is_armed(base_mode: int) -> bool:
    return bool(int(base_mode) & MAV_MODE_FLAG_SAFETY_ARMED)


# ---- frames -------------------------------------------------------------------------------------


def world_to_ned(v_world: np.ndarray) -> np.ndarray:
    """A vector in W (x fwd, y left, z up) -> local NED (the same function maps NED -> W)."""
    return S_FLIP @ np.asarray(v_world, dtype=float)


ned_to_world = world_to_ned
flu_to_frd = world_to_ned
frd_to_flu = world_to_ned


def R_world_body_to_ned_frd(R_world_body: np.ndarray) -> np.ndarray:
    return S_FLIP @ np.asarray(R_world_body, dtype=float) @ S_FLIP


R_ned_frd_to_world_body = R_world_body_to_ned_frd


def quat_ned_frd_from_R_world_body(R_world_body: np.ndarray) -> np.ndarray:
    """MAVLink quaternion [w, x, y, z] of FRD in NED from our R_world_body."""
    q = quat_from_R(R_world_body_to_ned_frd(R_world_body))
    return q if q[0] >= 0 else -q


def R_world_body_from_quat_ned_frd(q_ned_frd) -> np.ndarray:
    q = np.asarray(q_ned_frd, dtype=float)
    n = float(np.linalg.norm(q))
    if not math.isfinite(n) or n < 1e-6:
        raise ValueError("invalid quaternion")
    return R_ned_frd_to_world_body(R_from_quat(q / n))


@dataclass
class Odometry:
    """State in our frames, parsed from PX4 ODOMETRY (or LOCAL_POSITION_NED + ATTITUDE_QUATERNION)."""

    time_usec: int
    p_world: np.ndarray
    v_world: np.ndarray
    R_world_body: np.ndarray
    omega_body: np.ndarray


MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD, MAV_FRAME_BODY_FRD = 1, 20, 12


def odometry_from_fields(time_usec: int, child_frame_id: int, pos_ned, q_ned_frd, vel, rates_frd) -> Odometry:
    """ODOMETRY fields -> our frames. PX4 sends the velocity in ``child_frame_id`` (BODY_FRD)."""
    R = R_world_body_from_quat_ned_frd(q_ned_frd)
    vel = np.asarray(vel, dtype=float)
    v_world = R @ frd_to_flu(vel) if child_frame_id == MAV_FRAME_BODY_FRD else ned_to_world(vel)
    return Odometry(int(time_usec), ned_to_world(pos_ned), v_world, R, frd_to_flu(rates_frd))


def odometry_fields(p_world, v_world, R_world_body, omega_body) -> dict:
    """Our state -> ODOMETRY keyword fields (frame LOCAL_NED, child BODY_FRD, velocity in FRD)."""
    R = np.asarray(R_world_body, dtype=float)
    p, v_frd = world_to_ned(p_world), flu_to_frd(R.T @ np.asarray(v_world, dtype=float))
    w = flu_to_frd(omega_body)
    return dict(
        frame_id=MAV_FRAME_LOCAL_NED, child_frame_id=MAV_FRAME_BODY_FRD,
        x=p[0], y=p[1], z=p[2], q=[float(c) for c in quat_ned_frd_from_R_world_body(R)],
        vx=v_frd[0], vy=v_frd[1], vz=v_frd[2], rollspeed=w[0], pitchspeed=w[1], yawspeed=w[2],
    )


def all_finite(*arrays) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(a, dtype=float)))) for a in arrays)


# ---- setpoints ----------------------------------------------------------------------------------


def thrust_body_frd(force_body_flu: np.ndarray, max_total_thrust: float) -> np.ndarray:
    """Body force [N] (FLU) -> PX4 normalised thrust_body (FRD), each component clipped to [-1, 1]."""
    t = flu_to_frd(force_body_flu) / float(max_total_thrust)
    return np.clip(t, -1.0, 1.0)


def force_body_flu(thrust_body: np.ndarray, max_total_thrust: float) -> np.ndarray:
    """Inverse of :func:`thrust_body_frd` (the emulator's side)."""
    return frd_to_flu(np.asarray(thrust_body, dtype=float)) * float(max_total_thrust)


def thrust_body_payload(base_payload: bytes, thrust_body) -> bytes:
    """Append the thrust_body[3] extension to a packed SET_ATTITUDE_TARGET base payload."""
    ext = _THRUST_BODY.pack(*(float(x) for x in thrust_body))
    return bytes(base_payload[:SET_ATTITUDE_TARGET_BASE_LEN]) + ext


def thrust_body_from_msgbuf(msgbuf: bytes) -> np.ndarray | None:
    """Read thrust_body[3] from a received MAVLink 2 SET_ATTITUDE_TARGET frame (zeros if truncated)."""
    if len(msgbuf) < 10 or msgbuf[0] != 0xFD:
        return None
    plen = msgbuf[1]
    n0 = SET_ATTITUDE_TARGET_BASE_LEN
    payload = bytes(msgbuf[10 : 10 + plen]).ljust(n0 + 12, b"\0")
    return np.array(_THRUST_BODY.unpack(payload[n0 : n0 + 12]))


def rotor_controls(thrust: np.ndarray, T_max: float) -> np.ndarray:
    """Rotor thrusts [N] -> normalised motor controls in [0, 1]."""
    return np.clip(np.asarray(thrust, dtype=float) / float(T_max), 0.0, 1.0)


def tilt_controls(tilt: np.ndarray, tilt_range: float) -> np.ndarray:
    """Tilt angles [rad] -> normalised servo controls in [-1, 1] (+-tilt_range full scale)."""
    return np.clip(np.asarray(tilt, dtype=float) / float(tilt_range), -1.0, 1.0)


def pad8(values) -> list[float]:
    """An actuator-control group is 8 floats; unused slots are 0 (neutral)."""
    out = [0.0] * 8
    for i, v in enumerate(list(values)[:8]):
        out[i] = float(v)
    return out


def timesync_offset_ns(ts1_local_ns: int, tc1_remote_ns: int, now_local_ns: int) -> tuple[int, int]:
    """NTP-style TIMESYNC: (remote - local clock offset, round trip) in ns."""
    rtt = now_local_ns - ts1_local_ns
    return tc1_remote_ns - (ts1_local_ns + now_local_ns) // 2, rtt
