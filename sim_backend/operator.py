"""Operator-hand model: a 6-D spring-damper between the handle and an intended hand pose.

The hand grasps the handle at the pose it finds it in (the *grasp anchor*) and then follows a
script of timed segments (loadable from TOML as a list of tables):

  kind = "hold"     spring to the anchor (hand still)
  kind = "move"     spring to anchor + offset (rotation: + rot_offset, a rotation vector in W),
                    reached with a smooth (quintic) profile over ``move_time``, then held
  kind = "push"     like "move" (reached instantly) but the spring force saturates at force_max:
                    the hand leans towards a target it may not reach
  kind = "wrench"   a constant, known wrench [force; torque] in W, regardless of the handle motion
  kind = "release"  hand off: zero wrench; the next grasp re-anchors at the handle pose then
  kind = "none"     same as release (used for "no hand")

All wrenches are world-aligned at the handle origin (pinocchio LOCAL_WORLD_ALIGNED), so the arm
sim applies tau_ext = J^T w. Feedback wrenches on the arm therefore really push the hand's spring.

Example profile (TOML)::

    stiffness_t = 200.0
    [[segments]]
    kind = "hold"
    duration = 1.0
    [[segments]]
    kind = "move"
    duration = 3.0
    offset = [0.06, 0.0, 0.0]
    move_time = 0.8
    [[segments]]
    kind = "release"
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import pinocchio as pin

from teleop.config import doc, load
from teleop.lie import log_so3

Kind = Literal["hold", "move", "push", "wrench", "release", "none"]
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class HandSegment:
    kind: Kind = field(default="hold", metadata=doc("hold|move|push|wrench|release|none"))
    duration: float = field(default=1.0, metadata=doc("segment length [s] (the last one lasts forever)"))
    offset: Vec3 = field(default=(0.0, 0.0, 0.0), metadata=doc("move/push target minus grasp anchor, W [m]"))
    rot_offset: Vec3 = field(default=(0.0, 0.0, 0.0), metadata=doc("move/push rotation vector, W [rad]"))
    move_time: float = field(default=0.5, metadata=doc("move: time to reach the offset [s]"))
    force_max: float = field(default=5.0, metadata=doc("push: saturation of the spring force [N]"))
    force: Vec3 = field(default=(0.0, 0.0, 0.0), metadata=doc("wrench: constant force, W [N]"))
    torque: Vec3 = field(default=(0.0, 0.0, 0.0), metadata=doc("wrench: constant torque, W [N m]"))


@dataclass(frozen=True)
class HandParams:
    stiffness_t: float = field(default=200.0, metadata=doc("hand translational stiffness [N/m]"))
    damping_t: float = field(default=8.0, metadata=doc("hand translational damping [N s/m]"))
    stiffness_r: float = field(default=2.0, metadata=doc("hand rotational stiffness [N m/rad]"))
    damping_r: float = field(default=0.05, metadata=doc("hand rotational damping [N m s/rad]"))
    segments: tuple[HandSegment, ...] = field(
        default=(HandSegment(kind="none"),), metadata=doc("the script, played in order from t = 0")
    )


def _quintic(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


class OperatorHand:
    """``wrench(t, p, R, v, omega)`` -> [f; tau] on the handle (W-aligned, at the handle)."""

    def __init__(self, params: HandParams | None = None) -> None:
        self.params = params or HandParams()
        self._starts = np.cumsum([0.0] + [s.duration for s in self.params.segments])[:-1]
        self._starts_list = self._starts.tolist()  # for bisect (same values as searchsorted)
        self._p_anchor: np.ndarray | None = None
        self._R_anchor = np.eye(3)
        self.w = np.zeros(6)  # last wrench [N, N m]
        self.p_target = np.zeros(3)  # last intended hand position (diagnostics) [m]
        self._seg_i = -1  # cached active segment (the script is played forwards)
        self._seg_lo, self._seg_hi = math.inf, -math.inf
        self._Rt_key: tuple | None = None  # (anchor id, segment index, s) of the cached R_t
        self._Rt = np.eye(3)

    @classmethod
    def from_toml(cls, path: str | Path, overrides: Iterable[str] = ()) -> OperatorHand:
        """Hand model from a TOML file: top-level gains plus ``[[segments]]`` tables."""
        return cls(load(HandParams, path, overrides))

    @classmethod
    def none(cls) -> OperatorHand:
        return cls(HandParams(segments=(HandSegment(kind="none"),)))

    @classmethod
    def constant_wrench(cls, force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0)) -> OperatorHand:
        return cls(HandParams(segments=(HandSegment(kind="wrench", force=tuple(force), torque=tuple(torque)),)))

    def segment(self, t: float) -> tuple[HandSegment, float]:
        """Active segment at t and the time since it began."""
        i = self._segment_index(t)
        return self.params.segments[i], t - self._starts_list[i]

    def _segment_index(self, t: float) -> int:
        if not self._seg_lo <= t < self._seg_hi:  # cache miss (a new segment): bisect the starts
            st = self._starts_list
            i = max(bisect_right(st, t) - 1, 0)
            self._seg_i = i
            self._seg_lo = st[i] if i > 0 else -math.inf
            self._seg_hi = st[i + 1] if i + 1 < len(st) else math.inf
        return self._seg_i

    def wrench(self, t: float, p: np.ndarray, R: np.ndarray, v: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """[f; tau] on the handle (the live ``self.w`` buffer)."""
        self.w[:] = self.wrench_values(t, p, R, v.tolist() + omega.tolist())
        return self.w

    def wrench_values(self, t: float, p: np.ndarray, R: np.ndarray, twist: list[float]) -> tuple[float, ...]:
        """``wrench`` with the handle twist [v; omega] as six floats; returns the wrench as six floats
        (``wrench`` also keeps them in ``self.w``)."""
        i = self._segment_index(t)
        seg = self.params.segments[i]
        pr, kind = self.params, seg.kind
        if kind == "release" or kind == "none":
            self._p_anchor = None
            return _ZERO6
        if kind == "wrench":
            return (*seg.force, *seg.torque)
        if self._p_anchor is None:  # grasp: anchor where the handle is
            self._p_anchor, self._R_anchor = p.copy(), R.copy()
            self._Rt_key = None
        s = 0.0 if kind == "hold" else 1.0
        if kind == "move":
            s = _quintic((t - self._starts_list[i]) / seg.move_time) if seg.move_time > 0 else 1.0
        key = (id(self._p_anchor), i, s)
        if key != self._Rt_key:  # the intended pose changes only while a move is under way
            (ax, ay, az), (ox, oy, oz) = self._p_anchor.tolist(), seg.offset
            self.p_target[:] = (ax + s * ox, ay + s * oy, az + s * oz)
            rx, ry, rz = seg.rot_offset
            self._Rt = np.dot(pin.exp3(np.array((s * rx, s * ry, s * rz))), self._R_anchor)  # = exp_so3(.) @ R_a
            self._Rt_key = key
        tx, ty, tz = self.p_target.tolist()
        px, py, pz = p.tolist()
        kt = pr.stiffness_t
        fx, fy, fz = kt * (tx - px), kt * (ty - py), kt * (tz - pz)
        if kind == "push":
            n = math.sqrt(fx * fx + fy * fy + fz * fz)
            if n > seg.force_max:
                c = seg.force_max / n
                fx, fy, fz = fx * c, fy * c, fz * c
        rx, ry, rz = _log_so3(np.dot(self._Rt, R.T))
        vx, vy, vz, ox, oy, oz = twist
        dt_, kr, dr = pr.damping_t, pr.stiffness_r, pr.damping_r
        return (fx - dt_ * vx, fy - dt_ * vy, fz - dt_ * vz, kr * rx - dr * ox, kr * ry - dr * oy, kr * rz - dr * oz)


_ZERO6 = (0.0,) * 6


def _log_so3(R: np.ndarray) -> tuple[float, float, float]:
    """teleop.lie.log_so3 (same formula and branches) in scalar arithmetic (math.acos: the result can
    differ from log_so3's in the last bit)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    cos_t = min(max(0.5 * (r00 + r11 + r22 - 1.0), -1.0), 1.0)
    theta = math.acos(cos_t)  # (numpy's arccos, as in log_so3, can differ in the last bit)
    if theta < 1e-9 or math.pi - theta < 1e-6:
        return tuple(log_so3(R).tolist())
    c = theta / (2.0 * math.sin(theta))
    return c * (r21 - r12), c * (r02 - r20), c * (r10 - r01)
