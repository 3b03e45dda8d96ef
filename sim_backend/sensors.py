"""Measurement model: a latency ring buffer of true states plus seeded white noise.

Each physics step pushes the true state; a read returns the sample ``latency`` old with noise drawn
from the sim's numpy Generator (same seed and same call sequence -> same measurements).
"""

from __future__ import annotations

import math

import numpy as np

from sim_backend.vehicle_config import SensorConfig
from teleop.lie import exp_so3


class SensorModel:
    """Delayed, noisy copies of (t, p, v, R, omega)."""

    def __init__(self, config: SensorConfig, dt: float, rng: np.random.Generator):
        self.config = config
        self.rng = rng
        self.delay_steps = int(round(config.latency / dt))
        n = self.delay_steps + 1
        self._t = np.zeros(n)
        self._p = np.zeros((n, 3))
        self._v = np.zeros((n, 3))
        self._R = np.tile(np.eye(3), (n, 1, 1))
        self._w = np.zeros((n, 3))
        self._head = 0
        self._count = 0

    def push(self, t: float, p: np.ndarray, v: np.ndarray, R: np.ndarray, omega: np.ndarray) -> None:
        """Record the true state of this physics step."""
        self._head = (self._head + 1) % self._t.size
        h = self._head
        self._t[h] = t
        self._p[h] = p
        self._v[h] = v
        self._R[h] = R
        self._w[h] = omega
        self._count += 1

    def _delayed_index(self) -> int:
        lag = min(self.delay_steps, max(self._count - 1, 0))
        return (self._head - lag) % self._t.size

    def measure(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t, p_world, v_world, R_world_body, omega_body) of the delayed sample, with noise (copies)."""
        c, rng = self.config, self.rng
        i = self._delayed_index()
        # sample + noise allocates the copy (same values, same draws in the same order as copy-then-add)
        p = self._p[i] + rng.normal(0.0, c.position_std, 3) if c.position_std > 0 else self._p[i].copy()
        v = self._v[i] + rng.normal(0.0, c.velocity_std, 3) if c.velocity_std > 0 else self._v[i].copy()
        R = self._R[i] @ _exp_so3(rng.normal(0.0, c.attitude_std, 3)) if c.attitude_std > 0 else self._R[i].copy()
        w = self._w[i] + rng.normal(0.0, c.gyro_std, 3) if c.gyro_std > 0 else self._w[i].copy()
        return float(self._t[i]), p, v, R, w


_I3 = np.eye(3)


def _exp_so3(w: np.ndarray) -> np.ndarray:
    """teleop.lie.exp_so3 with the same operations in the same order (bit-identical), minus the
    wrapper calls (np.linalg.norm, np.eye, a nested-list np.array)."""
    theta = math.sqrt(w.dot(w))  # = np.linalg.norm(w)
    if theta < 1e-9:
        return exp_so3(w)
    wx, wy, wz = w.tolist()
    K = np.array((0.0, -wz, wy, wz, 0.0, -wx, -wy, wx, 0.0)).reshape(3, 3)  # hat(w)
    E = (math.sin(theta) / theta) * K
    E += _I3
    E += ((1.0 - math.cos(theta)) / theta**2) * K @ K
    return E
