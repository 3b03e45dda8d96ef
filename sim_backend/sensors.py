"""Measurement model: a latency ring buffer of true states plus seeded white noise.

Each physics step pushes the true state; a read returns the sample ``latency`` old with noise drawn
from the sim's numpy Generator (same seed and same call sequence -> same measurements).
The ring is one preallocated array (a row per physics step); the vehicle sim writes its raw
free-flyer state into it (q, body twist: :meth:`SensorModel.push_body`, or the rigid body's commit
kernel with :meth:`SensorModel.next_slot`). The world-frame quantities of a sample (R, v_world) and
the noise are computed when it is read (200 Hz) by the kernel
:func:`~sim_backend.vehicle_kernels.measure_sample`; the standard normal draws stay with the Generator.
"""

from __future__ import annotations

import numpy as np

from sim_backend.vehicle_config import SensorConfig
from sim_backend.vehicle_kernels import measure_sample, ring_push

ROW = 20  # ring row: [kind, t, ...]: kind 0 = [q (7), v_body (6)], kind 1 = [p, v_world, R (9), omega]


class SensorModel:
    """Delayed, noisy copies of (t, p, v, R, omega)."""

    def __init__(self, config: SensorConfig, dt: float, rng: np.random.Generator):
        self.config = config
        self.rng = rng
        self.delay_steps = int(round(config.latency / dt))
        self._n = self.delay_steps + 1
        # the ring (rows as in ROW; writers fill next_slot()'s row); all rows start as the body sample
        # q = identity at rest (the same values as a world sample p = v = omega = 0, R = I)
        self.ring = np.zeros((self._n, ROW))
        self.ring[:, 8] = 1.0  # quaternion w
        self._head = 0
        self._count = 0
        self._std = np.array([config.position_std, config.velocity_std, config.attitude_std, config.gyro_std],
                             float)
        self._n_noise = 3 * int(np.count_nonzero(self._std > 0.0))  # standard normal draws per measurement
        self._no_draws = np.zeros(0)
        measure_sample(self.ring[0], self._std, np.zeros(12), np.zeros(18))  # warm-up
        ring_push(self.ring, 0, 0.0, self.ring[0, 2:9].copy(), self.ring[0, 9:15].copy())  # (no change)

    def push(self, t: float, p: np.ndarray, v: np.ndarray, R: np.ndarray, omega: np.ndarray) -> None:
        """Record the true state of this physics step (world-frame p, v; attitude R; body rate)."""
        row = self.ring[self.next_slot()]
        row[0], row[1] = 1.0, float(t)
        row[2:5], row[5:8], row[8:17], row[17:20] = p, v, np.asarray(R, float).reshape(9), omega

    def push_body(self, t: float, q: np.ndarray, v_body: np.ndarray) -> None:
        """Record the true state as the free-flyer configuration q (xyz + quaternion xyzw) and body
        twist [R^T p_dot; omega] (copied into the ring)."""
        ring_push(self.ring, self.next_slot(), float(t), _vec(q, 7), _vec(v_body, 6))

    def next_slot(self) -> int:
        """Advance the ring head and return its row index: the caller must fill that row now."""
        h = self._head + 1
        if h == self._n:
            h = 0
        self._head = h
        self._count += 1
        return h

    def _delayed_index(self) -> int:
        lag = min(self.delay_steps, max(self._count - 1, 0))
        return (self._head - lag) % self._n

    def measure(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t, p_world, v_world, R_world_body, omega_body) of the delayed sample, with noise (fresh arrays:
        views of one new buffer).

        Noise: p + n_p, v + n_v, R exp(hat(n_R)), omega + n_w, with n ~ N(0, std^2) per axis drawn in
        the order p, v, R, omega (a block with std 0 draws nothing); the draws are ``std * z`` of one
        ``standard_normal`` call, the same numbers as ``normal(0, std, 3)`` per block."""
        row = self.ring[self._delayed_index()]
        z = self.rng.standard_normal(self._n_noise) if self._n_noise else self._no_draws
        out = np.empty(18)
        measure_sample(row, self._std, z, out)
        return float(row[1]), out[0:3], out[3:6], out[6:15].reshape(3, 3), out[15:18]


def _vec(x: np.ndarray, n: int) -> np.ndarray:
    """x as a C-contiguous, writeable float64 (n,) array (the kernels' argument type)."""
    a = np.ascontiguousarray(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"expected {n} values, got shape {a.shape}")
    return a if a.flags.writeable else a.copy()
