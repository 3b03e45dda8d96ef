"""Measurement model: a latency ring buffer of true states plus seeded white noise.

Each physics step pushes the true state; a read returns the sample ``latency`` old with noise drawn
from the sim's numpy Generator (same seed and same call sequence -> same measurements).
The vehicle sim pushes its raw free-flyer state (:meth:`SensorModel.push_body`: q, body twist;
two small copies per physics step); the world-frame quantities of a sample (R, v_world) and the noise
are computed when it is read (200 Hz), on Python floats.
"""

from __future__ import annotations

import math

import numpy as np

from sim_backend.rigid_body import rotation_tuple
from sim_backend.vehicle_config import SensorConfig


class SensorModel:
    """Delayed, noisy copies of (t, p, v, R, omega)."""

    def __init__(self, config: SensorConfig, dt: float, rng: np.random.Generator):
        self.config = config
        self.rng = rng
        self.delay_steps = int(round(config.latency / dt))
        self._n = self.delay_steps + 1
        # entries: (t, q, v_body) from push_body or (t, p, v_world, R, omega) from push
        self._ring: list[tuple] = [(0.0, np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3))] * self._n
        self._head = 0
        self._count = 0
        self._std = (float(config.position_std), float(config.velocity_std), float(config.attitude_std),
                     float(config.gyro_std))
        self._n_noise = 3 * sum(s > 0.0 for s in self._std)  # standard normal draws per measurement

    def push(self, t: float, p: np.ndarray, v: np.ndarray, R: np.ndarray, omega: np.ndarray) -> None:
        """Record the true state of this physics step (world-frame p, v; attitude R; body rate)."""
        self._store((float(t), np.array(p, float), np.array(v, float), np.array(R, float),
                     np.array(omega, float)))

    def push_body(self, t: float, q: np.ndarray, v_body: np.ndarray) -> None:
        """Record the true state as the free-flyer configuration q (xyz + quaternion xyzw) and body
        twist [R^T p_dot; omega] (copies)."""
        h = self._head + 1
        if h == self._n:
            h = 0
        self._head = h
        self._ring[h] = (t, q.copy(), v_body.copy())
        self._count += 1

    def _store(self, entry: tuple) -> None:
        self._head = (self._head + 1) % self._n
        self._ring[self._head] = entry
        self._count += 1

    def _delayed_index(self) -> int:
        lag = min(self.delay_steps, max(self._count - 1, 0))
        return (self._head - lag) % self._n

    def measure(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t, p_world, v_world, R_world_body, omega_body) of the delayed sample, with noise (fresh arrays).

        Noise: p + n_p, v + n_v, R exp(hat(n_R)), omega + n_w, with n ~ N(0, std^2) per axis drawn in
        the order p, v, R, omega (a block with std 0 draws nothing); the draws are ``std * z`` of one
        ``standard_normal`` call, the same numbers as ``normal(0, std, 3)`` per block."""
        e = self._ring[self._delayed_index()]
        if len(e) == 3:
            t, q, vb = e
            px, py, pz, x, y, z, w = q.tolist()
            bx, by, bz, ox, oy, oz = vb.tolist()
            R = rotation_tuple(x, y, z, w)
            vx = R[0] * bx + R[1] * by + R[2] * bz
            vy = R[3] * bx + R[4] * by + R[5] * bz
            vz = R[6] * bx + R[7] * by + R[8] * bz
        else:
            t, p, v, Ra, om = e
            px, py, pz = p.tolist()
            vx, vy, vz = v.tolist()
            R = tuple(Ra.ravel().tolist())
            ox, oy, oz = om.tolist()
        if self._n_noise:
            zs = self.rng.standard_normal(self._n_noise).tolist()
            k = 0
            sp, sv, sa, sg = self._std
            if sp > 0.0:
                px, py, pz = px + sp * zs[0], py + sp * zs[1], pz + sp * zs[2]
                k = 3
            if sv > 0.0:
                vx, vy, vz = vx + sv * zs[k], vy + sv * zs[k + 1], vz + sv * zs[k + 2]
                k += 3
            if sa > 0.0:
                R = _mul3(R, _exp_so3_tuple(sa * zs[k], sa * zs[k + 1], sa * zs[k + 2]))
                k += 3
            if sg > 0.0:
                ox, oy, oz = ox + sg * zs[k], oy + sg * zs[k + 1], oz + sg * zs[k + 2]
        return (float(t), np.array((px, py, pz)), np.array((vx, vy, vz)), np.array(R).reshape(3, 3),
                np.array((ox, oy, oz)))


def _exp_so3_tuple(x: float, y: float, z: float) -> tuple[float, ...]:
    """teleop.lie.exp_so3 (Rodrigues) of the rotation vector (x, y, z), row-major, on floats:
    I + a hat(w) + b hat(w)^2 with a = sin(theta)/theta, b = (1 - cos(theta))/theta^2."""
    theta = math.sqrt(x * x + y * y + z * z)
    if theta < 1e-9:
        a, b = 1.0, 0.5
    else:
        a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta**2
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z  # hat(w)^2 = w w^T - |w|^2 I
    return (1.0 - b * (yy + zz), -a * z + b * xy, a * y + b * xz,
            a * z + b * xy, 1.0 - b * (xx + zz), -a * x + b * yz,
            -a * y + b * xz, a * x + b * yz, 1.0 - b * (xx + yy))


def _mul3(A: tuple[float, ...], B: tuple[float, ...]) -> tuple[float, ...]:
    """Product of two row-major 3x3 matrices."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = A
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = B
    return (a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
            a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
            a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8)
