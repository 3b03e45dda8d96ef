"""Penalty spring-damper contact with regularised Coulomb friction.

A contact point is a sphere (centre P_i, radius r_i). Against a surface with outward normal n and
penetration delta > 0: F_n = max(0, k delta - c v_n) along n (damping only pushes, never pulls),
F_t = -mu F_n v_t / sqrt(|v_t|^2 + v_s^2) (Coulomb, smoothed below the slip velocity v_s; v_s grows
with F_n so the stick-phase slope mu F_n / v_s stays below ``friction_damping_max`` and the explicit
1 kHz step stays stable).
Surfaces: half-spaces (floor, walls) and axis-aligned solid boxes (obstacles).

The arithmetic is on Python floats (a handful of points and surfaces per step: numpy's per-call
overhead would dominate); :meth:`SurfaceSet.forces` takes and fills (N, 3) arrays, the world's
per-step path calls :meth:`SurfaceSet.point_force` / :func:`box_normal_depth` on the few points its
broad phase leaves.
"""

from __future__ import annotations

import math

import numpy as np

from sim_backend.world_config import ContactConfig, ObstacleConfig, PlaneConfig


class SurfaceSet:
    """All static surfaces of a world; ``forces`` fills per-point world forces."""

    def __init__(self, contact: ContactConfig, planes: tuple[PlaneConfig, ...],
                 obstacles: tuple[ObstacleConfig, ...]):
        self.c = contact
        self.names = [p.name for p in planes] + [o.name for o in obstacles]
        n = np.array([p.normal_world for p in planes], float).reshape(-1, 3)
        if n.size and np.any(np.linalg.norm(n, axis=1) <= 0):
            raise ValueError("plane normals must be non-zero")
        self.n = n / np.linalg.norm(n, axis=1, keepdims=True) if n.size else n
        self.offset = np.einsum("ij,ij->i", self.n, np.array([p.point_world for p in planes], float)
                                .reshape(-1, 3))
        self.box_c = np.array([o.center_world for o in obstacles], float).reshape(-1, 3)
        self.box_h = np.array([o.half_extents for o in obstacles], float).reshape(-1, 3)
        self.n_planes = len(planes)
        self.surface_force = np.zeros((len(self.names), 3))  # force ON the vehicle per surface [N], W
        self.planes = [(*nv, o) for nv, o in zip(self.n.tolist(), self.offset.tolist(), strict=True)]
        self.boxes = [(*c, *h) for c, h in zip(self.box_c.tolist(), self.box_h.tolist(), strict=True)]
        self._k, self._d, self._mu = float(contact.stiffness), float(contact.damping), float(contact.friction)
        self._vs, self._fd_max = float(contact.slip_velocity), float(contact.friction_damping_max)

    def near(self, p: np.ndarray, radius: float) -> bool:
        """Broad phase: could anything within ``radius`` of p touch a surface?"""
        px, py, pz = p.tolist()
        for nx, ny, nz, off in self.planes:
            if nx * px + ny * py + nz * pz - off < radius:
                return True
        for cx, cy, cz, hx, hy, hz in self.boxes:
            if abs(px - cx) < hx + radius and abs(py - cy) < hy + radius and abs(pz - cz) < hz + radius:
                return True
        return False

    def forces(self, P: np.ndarray, V: np.ndarray, radii: np.ndarray, F: np.ndarray) -> bool:
        """Contact forces on points P (N,3) moving at V (N,3) into F (N,3), world frame. Any contact?
        (``surface_force`` gets the per-surface sums.) Every point against every surface: the
        reference the world's broad phase is checked against."""
        F[:] = 0.0
        self.surface_force[:] = 0.0
        hit = False
        Vl = V.tolist()
        for i, ((x, y, z), r) in enumerate(zip(P.tolist(), radii.tolist(), strict=True)):
            for s, (nx, ny, nz, off) in enumerate(self.planes):
                gap = nx * x + ny * y + nz * z - off - r
                if gap < 0.0:
                    hit = True
                    f = self.point_force(-gap, nx, ny, nz, *Vl[i])
                    if f is not None:
                        F[i] += f
                        self.surface_force[s] += f
            for b, (cx, cy, cz, hx, hy, hz) in enumerate(self.boxes):
                qx, qy, qz = x - cx, y - cy, z - cz
                if abs(qx) - hx - r < 0.0 and abs(qy) - hy - r < 0.0 and abs(qz) - hz - r < 0.0:
                    nx, ny, nz, depth = box_normal_depth(qx, qy, qz, hx, hy, hz, r)
                    if depth > 0.0:
                        hit = True
                        f = self.point_force(depth, nx, ny, nz, *Vl[i])
                        if f is not None:
                            F[i] += f
                            self.surface_force[self.n_planes + b] += f
        return hit

    def point_force(self, depth: float, nx: float, ny: float, nz: float, vx: float, vy: float,
                    vz: float) -> tuple[float, float, float] | None:
        """Force on a sphere penetrating ``depth`` along the outward normal n at velocity v (W);
        None when the damped normal force would pull (no force)."""
        vn = nx * vx + ny * vy + nz * vz
        fn = self._k * depth - self._d * vn
        if fn <= 0.0:
            return None
        tx, ty, tz = vx - vn * nx, vy - vn * ny, vz - vn * nz
        mu_fn = self._mu * fn
        v_s = max(self._vs, mu_fn / self._fd_max)  # keep the stick slope stable
        s = mu_fn / math.sqrt(tx * tx + ty * ty + tz * tz + v_s * v_s)
        return fn * nx - s * tx, fn * ny - s * ty, fn * nz - s * tz


def box_normal_depth(qx: float, qy: float, qz: float, hx: float, hy: float, hz: float,
                     r: float) -> tuple[float, float, float, float]:
    """Outward normal and penetration of a sphere (centre q relative to the box centre, radius r)."""
    dx = qx - min(max(qx, -hx), hx)  # q - clip(q, -h, h)
    dy = qy - min(max(qy, -hy), hy)
    dz = qz - min(max(qz, -hz), hz)
    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
    if dist > 1e-12:
        return dx / dist, dy / dist, dz / dist, r - dist
    inside = (hx - abs(qx), hy - abs(qy), hz - abs(qz))  # centre inside: push out through the nearest face
    k = inside.index(min(inside))
    normal = [0.0, 0.0, 0.0]
    normal[k] = 1.0 if (qx, qy, qz)[k] >= 0.0 else -1.0
    return normal[0], normal[1], normal[2], r + inside[k]
