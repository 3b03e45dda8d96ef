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

from .core_kernels import command_map, deadband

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
    """eq. 10 component-wise into out (``core_kernels.deadband``, the one used by ``CommandMap``)."""
    e, k_m, l = (np.ascontiguousarray(x, dtype=float) for x in (e, k_m, l))
    if not (e.shape == k_m.shape == l.shape == out.shape and e.ndim == 1 and out.dtype == np.float64):
        raise ValueError("deadband_map: e, k_m, l, out must be float vectors of one length")
    deadband(e, k_m, l, out)
    return out


class CommandMap:
    """e_ee (O / R_0 frames) -> gated xi_c = [v_world; omega_world] (``core_kernels.command_map``)."""

    def __init__(self, params: CommandParams, R_world_operator: np.ndarray, R0: np.ndarray) -> None:
        self.params = params
        par = self._par = np.zeros(30)
        self.k_m, self.l = par[0:6], par[6:12]
        self.R_WO, self.R_W0 = par[12:21].reshape(3, 3), par[21:30].reshape(3, 3)
        self.k_m[:] = params.k_m
        self.l[:] = params.deadband
        self.R_WO[:] = np.asarray(R_world_operator, dtype=float)
        self.R_W0[:] = self.R_WO @ np.asarray(R0, dtype=float)  # neutral handle frame -> W
        self.mode: str = params.mode
        self._mask = _MASKS[self.mode]
        self._st = np.zeros(12)
        self.xi_O = self._st[0:6]  # ungated twist, operator frames (eq. 10)
        self.xi_c = self._st[6:12]  # gated twist [v_world; omega_world]
        command_map(np.zeros(6), par, self._mask, self._st.copy())  # compile / load now

    def set_mode(self, mode: str) -> None:
        if mode not in _MASKS:
            raise ValueError(f"unknown mode {mode!r}; expected one of {MODES}")
        self.mode = mode
        self._mask = _MASKS[mode]

    def map(self, e_ee: np.ndarray) -> np.ndarray:
        """Returns the live xi_c buffer."""
        e = np.ascontiguousarray(e_ee, dtype=float)
        if e.shape != (6,):
            raise ValueError("e_ee must have shape (6,)")
        command_map(e, self._par, self._mask, self._st)
        return self.xi_c

    def map_lists(self, e_ee) -> np.ndarray:
        """``map`` for e_ee given as six floats."""
        return self.map(e_ee)

    def zero(self) -> np.ndarray:
        self.xi_c[:] = 0.0
        return self.xi_c
