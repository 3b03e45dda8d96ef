"""Master command generation (paper eq. 10): deadband linear map + mode gate + operator -> world.

    xi_O,i = 0                                   if |e_i| <= l_i
           = K_M,i (e_i - l_i sgn(e_i))          otherwise,       e = [p_d - p_0; e_R]   (eq. 10)

e is in the operator frame O (the arm base); e_R is expressed in the neutral handle frame R_0, so
the rotation part is first mapped to O with R_0. Then
    v_world = R_WO xi_O[:3]          (linear velocity in W, DESIGN.md section 3)
    omega_world = R_WO R_0 xi_O[3:]  (angular rate in W; the aerial station maps it to B1 with R^T)
and the mode gate zeroes whole components *in the world frame*:
    position: [v, 0]   attitude: [0, omega]   full: [v, omega]   position_yaw: [v, (0, 0, omega_z)].
With R_WO = R_0 = I the map is exactly eq. 10 component-wise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from teleop.config import doc
from teleop.lie import rot_x, rot_y, rot_z

Mode = Literal["position", "attitude", "full", "position_yaw"]
MODES: tuple[str, ...] = ("position", "attitude", "full", "position_yaw")
# gate masks on [v_world; omega_world]
_MASKS = {
    "position": np.array([1, 1, 1, 0, 0, 0], dtype=float),
    "attitude": np.array([0, 0, 0, 1, 1, 1], dtype=float),
    "full": np.ones(6),
    "position_yaw": np.array([1, 1, 1, 0, 0, 1], dtype=float),
}


@dataclass(frozen=True)
class CommandParams:
    k_m: tuple[float, float, float, float, float, float] = field(
        default=(5.0, 5.0, 5.0, 2.0, 2.0, 2.0),
        metadata=doc("K_M: twist per unit deviation beyond the deadband [1/s] (eq. 10)"),
    )
    deadband: tuple[float, float, float, float, float, float] = field(
        default=(0.01, 0.01, 0.01, 0.05, 0.05, 0.05),
        metadata=doc("l: deadband per component [m, m, m, -, -, -] (e_R ~ sin(angle)) (eq. 10)"),
    )
    mode: Mode = field(default="position", metadata=doc("initial mode: position|attitude|full|position_yaw"))


def rotation_from_rpy_deg(rpy_deg: tuple[float, float, float]) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) from degrees."""
    r, p, y = np.deg2rad(np.asarray(rpy_deg, dtype=float))
    return rot_z(y) @ rot_y(p) @ rot_x(r)


def deadband_map(e: np.ndarray, k_m: np.ndarray, l: np.ndarray, out: np.ndarray) -> np.ndarray:
    """eq. 10 component-wise into out."""
    np.abs(e, out=out)
    out -= l
    np.maximum(out, 0.0, out=out)
    out *= np.sign(e)
    out *= k_m
    return out


class CommandMap:
    """e_ee (O / R_0 frames) -> gated xi_c = [v_world; omega_world]."""

    def __init__(self, params: CommandParams, R_world_operator: np.ndarray, R0: np.ndarray) -> None:
        self.params = params
        self.k_m = np.asarray(params.k_m, dtype=float)
        self.l = np.asarray(params.deadband, dtype=float)
        self.R_WO = np.array(R_world_operator, dtype=float)
        self.R_W0 = self.R_WO @ np.asarray(R0, dtype=float)  # neutral handle frame -> W
        self.mode: str = params.mode
        self._mask = _MASKS[self.mode]
        self._mask_t = tuple(self._mask.tolist())
        self._k_m, self._l = tuple(self.k_m.tolist()), tuple(self.l.tolist())
        self._R_WO, self._R_W0 = self.R_WO.tolist(), self.R_W0.tolist()
        self.xi_O = np.zeros(6)  # ungated twist, operator frames (eq. 10)
        self.xi_c = np.zeros(6)  # gated twist [v_world; omega_world]

    def set_mode(self, mode: str) -> None:
        if mode not in _MASKS:
            raise ValueError(f"unknown mode {mode!r}; expected one of {MODES}")
        self.mode = mode
        self._mask = _MASKS[mode]
        self._mask_t = tuple(self._mask.tolist())

    def map(self, e_ee: np.ndarray) -> np.ndarray:
        """Returns the live xi_c buffer. Same arithmetic as ``deadband_map`` + rotations + gate, on
        floats (six components: cheaper than a dozen numpy calls)."""
        return self.map_lists(e_ee.tolist())

    def map_lists(self, e_ee) -> np.ndarray:
        """``map`` for e_ee given as six floats."""
        x = [0.0] * 6
        for i, (e, k, l) in enumerate(zip(e_ee, self._k_m, self._l, strict=True)):
            a = abs(e) - l
            if a > 0.0 and e != 0.0:  # (sgn(0) = 0, as np.sign)
                x[i] = k * (a if e > 0.0 else -a)
        self.xi_O[:] = x
        vx, vy, vz, wx, wy, wz = x
        (a, b, c), (d, e, f), (g, h, i) = self._R_WO
        m = self._mask_t
        v = (a * vx + b * vy + c * vz, d * vx + e * vy + f * vz, g * vx + h * vy + i * vz)
        (a, b, c), (d, e, f), (g, h, i) = self._R_W0
        w = (a * wx + b * wy + c * wz, d * wx + e * wy + f * wz, g * wx + h * wy + i * wz)
        self.xi_c[:] = (v[0] * m[0], v[1] * m[1], v[2] * m[2], w[0] * m[3], w[1] * m[4], w[2] * m[5])
        return self.xi_c

    def zero(self) -> np.ndarray:
        self.xi_c[:] = 0.0
        return self.xi_c
