"""Desired-state integration on SE(3) from the filtered jerk (paper V.A: discrete-time, step dt).

State: T_d = (p_d in W, R_d = R_world_desired), xi_d = [v_d (W); Om_d (desired body frame)] and
dxi_d = [dv_d; dOm_d]. One step (semi-implicit Euler, the newest derivative drives the next level):

    dxi_d += dt jerk;   xi_d += dt dxi_d;   p_d += dt v_d;   R_d <- R_d exp(dt Om_d^)

``reset`` anchors T_d at the measured pose with zero twist and acceleration (fresh engage).
"""

from __future__ import annotations

import math

import numpy as np


def exp_so3_into(w1: float, w2: float, w3: float, out: np.ndarray) -> np.ndarray:
    """Rodrigues' formula in scalar arithmetic (same as teleop.lie.exp_so3), written into ``out``."""
    t2 = w1 * w1 + w2 * w2 + w3 * w3
    if t2 < 1e-18:
        a, b = 1.0, 0.5
    else:
        t = math.sqrt(t2)
        a, b = math.sin(t) / t, (1.0 - math.cos(t)) / t2
    out[:] = ((1.0 - b * (w2 * w2 + w3 * w3), -a * w3 + b * w1 * w2, a * w2 + b * w1 * w3),
              (a * w3 + b * w1 * w2, 1.0 - b * (w1 * w1 + w3 * w3), -a * w1 + b * w2 * w3),
              (-a * w2 + b * w1 * w3, a * w1 + b * w2 * w3, 1.0 - b * (w1 * w1 + w2 * w2)))
    return out


class DesiredState:
    def __init__(self):
        self.p_d = np.zeros(3)
        self.R_d = np.eye(3)
        self.xi_d = np.zeros(6)  # [v_d; Om_d]
        self.dxi_d = np.zeros(6)  # [dv_d; dOm_d]
        self._dR = np.eye(3)
        self._R_tmp = np.eye(3)
        self._n = 0

    @property
    def v_d(self) -> np.ndarray:
        return self.xi_d[:3]

    @property
    def Om_d(self) -> np.ndarray:
        return self.xi_d[3:]

    @property
    def dv_d(self) -> np.ndarray:
        return self.dxi_d[:3]

    @property
    def dOm_d(self) -> np.ndarray:
        return self.dxi_d[3:]

    def reset(self, p: np.ndarray, R: np.ndarray) -> None:
        """Anchor at the measured pose (re-orthonormalised), zero twist and acceleration."""
        self.p_d[:] = p
        U, _, Vt = np.linalg.svd(R)
        self.R_d[:] = U @ Vt
        self.xi_d[:] = 0.0
        self.dxi_d[:] = 0.0

    def step(self, jerk: np.ndarray, dt: float) -> None:
        self.dxi_d += dt * jerk
        self.xi_d += dt * self.dxi_d
        self.p_d += dt * self.xi_d[:3]
        w1, w2, w3 = self.xi_d[3:].tolist()
        if w1 != 0.0 or w2 != 0.0 or w3 != 0.0:
            exp_so3_into(dt * w1, dt * w2, dt * w3, self._dR)
            np.matmul(self.R_d, self._dR, out=self._R_tmp)
            self.R_d[:] = self._R_tmp
        self._n += 1
        if self._n % 1000 == 0:  # keep R_d on SO(3) against round-off drift
            U, _, Vt = np.linalg.svd(self.R_d)
            self.R_d[:] = U @ Vt
