"""Desired-state integration on SE(3) from the filtered jerk (paper V.A: discrete-time, step dt).

State: T_d = (p_d in W, R_d = R_world_desired), xi_d = [v_d (W); Om_d (desired body frame)] and
dxi_d = [dv_d; dOm_d]. One step (semi-implicit Euler, the newest derivative drives the next level):

    dxi_d += dt jerk;   xi_d += dt dxi_d;   p_d += dt v_d;   R_d <- R_d exp(dt Om_d^)

The step is the numba kernel ``desired_step`` of :mod:`aerial_station.core_kernels` (the core's fused
kernel calls the same function); the four arrays are views of one flat buffer (layout there).
``reset`` anchors T_d at the measured pose with zero twist and acceleration (fresh engage).
"""

from __future__ import annotations

import numpy as np

from aerial_station import core_kernels as ck

RENORMALISE_EVERY = 1000  # steps between projections of R_d back onto SO(3) (round-off drift)


def exp_so3_into(w1: float, w2: float, w3: float, out: np.ndarray) -> np.ndarray:
    """Rodrigues' formula (same as teleop.lie.exp_so3), written into the (3, 3) array ``out``."""
    out[:] = np.reshape(ck.exp_so3_entries(float(w1), float(w2), float(w3)), (3, 3))
    return out


class DesiredState:
    def __init__(self, *, buffer=None):
        """``buffer``: optional (N_DES_X,) float64 array to keep the state in (default a new one)."""
        self._x = ck.buffer(buffer, (ck.N_DES_X,))  # [p_d; R_d (row-major); xi_d; dxi_d]
        self._x[:] = 0.0
        self.p_d = self._x[0:3]
        self.R_d = self._x[3:12].reshape(3, 3)
        self.R_d[:] = np.eye(3)
        self.xi_d = self._x[12:18]  # [v_d; Om_d]
        self.dxi_d = self._x[18:24]  # [dv_d; dOm_d]
        self._n = 0
        ck.desired_step(np.zeros(6), 0.0, self._x.copy())  # warm-up: compile or load the kernel now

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
        if not ck.desired_step(jerk, float(dt), self._x):
            raise ValueError("DesiredState.step: expected a 6-vector jerk")
        self.count_step()

    def count_step(self) -> None:
        """Count one step; every RENORMALISE_EVERY steps project R_d back onto SO(3) against round-off drift
        (the core calls this after its fused kernel advanced the state)."""
        self._n += 1
        if self._n % RENORMALISE_EVERY == 0:
            U, _, Vt = np.linalg.svd(self.R_d)
            self.R_d[:] = U @ Vt
