"""Penalty spring-damper contact with regularised Coulomb friction, vectorised over points.

A contact point is a sphere (centre P_i, radius r_i). Against a surface with outward normal n and
penetration delta > 0: F_n = max(0, k delta - c v_n) along n (damping only pushes, never pulls),
F_t = -mu F_n v_t / sqrt(|v_t|^2 + v_s^2) (Coulomb, smoothed below the slip velocity v_s; v_s grows
with F_n so the stick-phase slope mu F_n / v_s stays below ``friction_damping_max`` and the explicit
1 kHz step stays stable).
Surfaces: half-spaces (floor, walls) and axis-aligned solid boxes (obstacles).
"""

from __future__ import annotations

import numpy as np

from sim_backend.world_config import ContactConfig, ObstacleConfig, PlaneConfig

_any = np.logical_or.reduce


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
        self._planes = [(*nv, o) for nv, o in zip(self.n.tolist(), self.offset.tolist(), strict=True)]
        self._boxes = [(*c, *h) for c, h in zip(self.box_c.tolist(), self.box_h.tolist(), strict=True)]

    def near(self, p: np.ndarray, radius: float) -> bool:
        """Broad phase: could anything within ``radius`` of p touch a surface? (scalar arithmetic:
        a handful of planes and boxes per world, checked every physics step)"""
        px, py, pz = p.tolist()
        for nx, ny, nz, off in self._planes:
            if nx * px + ny * py + nz * pz - off < radius:
                return True
        for cx, cy, cz, hx, hy, hz in self._boxes:
            if abs(px - cx) < hx + radius and abs(py - cy) < hy + radius and abs(pz - cz) < hz + radius:
                return True
        return False

    def forces(self, P: np.ndarray, V: np.ndarray, radii: np.ndarray, F: np.ndarray) -> bool:
        """Contact forces on points P (N,3) moving at V (N,3) into F (N,3), world frame. Any contact?"""
        F[:] = 0.0
        self.surface_force[:] = 0.0
        hit = False
        if self.n_planes:
            gap = P @ self.n.T - self.offset - radii[:, None]  # (N, S)
            if _any(gap < 0.0, axis=None):
                for i, s in zip(*np.nonzero(gap < 0.0), strict=True):
                    f = self._point_force(-gap[i, s], self.n[s], V[i])
                    F[i] += f
                    self.surface_force[s] += f
                hit = True
        if len(self.box_c):
            Q = P[:, None, :] - self.box_c[None, :, :]  # (N, M, 3)
            outside = np.abs(Q) - self.box_h[None] - radii[:, None, None]
            near = (outside < 0.0).all(axis=2)
            if near.any():
                for i, b in zip(*np.nonzero(near), strict=True):
                    normal, depth = _box_normal_depth(Q[i, b], self.box_h[b], radii[i])
                    if depth > 0.0:
                        f = self._point_force(depth, normal, V[i])
                        F[i] += f
                        self.surface_force[self.n_planes + b] += f
                        hit = True
        return hit

    def _point_force(self, depth: float, normal: np.ndarray, v: np.ndarray) -> np.ndarray:
        c = self.c
        vn = float(normal @ v)
        fn = c.stiffness * depth - c.damping * vn
        if fn <= 0.0:
            return np.zeros(3)
        vt = v - vn * normal
        mu_fn = c.friction * fn
        v_s = max(c.slip_velocity, mu_fn / c.friction_damping_max)  # keep the stick slope stable
        slip = np.sqrt(vt @ vt + v_s * v_s)
        return fn * normal - (mu_fn / slip) * vt


def _box_normal_depth(q: np.ndarray, h: np.ndarray, r: float) -> tuple[np.ndarray, float]:
    """Outward normal and penetration of a sphere (centre q relative to the box centre, radius r)."""
    closest = np.clip(q, -h, h)
    diff = q - closest
    dist = float(np.sqrt(diff @ diff))
    if dist > 1e-12:
        return diff / dist, r - dist
    inside = h - np.abs(q)  # centre inside: push out through the nearest face
    k = int(np.argmin(inside))
    normal = np.zeros(3)
    normal[k] = 1.0 if q[k] >= 0.0 else -1.0
    return normal, r + float(inside[k])
