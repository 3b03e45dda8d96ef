"""External force profiles on the body: a manual pull and seeded wind gusts (world-frame forces)."""

from __future__ import annotations

import math

import numpy as np

from sim_backend.world_config import GustConfig, PullConfig


class ManualPull:
    """Trapezoidal force profile along a fixed world direction, applied at a body point."""

    def __init__(self, c: PullConfig):
        self.c = c
        d = np.asarray(c.direction_world, float)
        self.direction = d / np.linalg.norm(d)
        self.point_body = np.asarray(c.point_body, float)
        self.direction_list = tuple(self.direction.tolist())  # the same, as floats (per-step arithmetic)
        self.point_list = tuple(self.point_body.tolist())

    def magnitude(self, t: float) -> float:
        c = self.c
        x = t - c.t_start
        if x <= 0.0:
            return 0.0
        if c.ramp > 0 and x < c.ramp:
            return c.force * x / c.ramp
        x -= c.ramp
        if x < c.hold:
            return c.force
        x -= c.hold
        if c.ramp > 0 and x < c.ramp:
            return c.force * (1.0 - x / c.ramp)
        return 0.0

    def force_world(self, t: float) -> np.ndarray:
        return self.magnitude(t) * self.direction


class Gusts:
    """Mean wind + raised-cosine gust pulses at Poisson arrival times, drawn lazily from a seed."""

    def __init__(self, c: GustConfig):
        self.c = c
        self.rng = np.random.default_rng(c.seed)
        self.mean = np.asarray(c.mean_force_world, float)
        self.active: list[tuple[float, float, np.ndarray]] = []  # (t0, duration, peak force vector)
        self.t_next = self._interval()
        self._f = np.zeros(3)

    def _interval(self) -> float:
        return float(self.rng.exponential(1.0 / self.c.rate)) if self.c.rate > 0 else float("inf")

    def _new_gust(self, t0: float) -> tuple[float, float, np.ndarray]:
        c = self.c
        d = self.rng.normal(size=3)
        if c.horizontal_only:
            d[2] = 0.0
        d /= max(np.linalg.norm(d), 1e-12)
        peak = float(self.rng.uniform(0.3, 1.0)) * c.force_max
        return t0, float(self.rng.uniform(*c.duration)), peak * d

    def force_world(self, t: float) -> np.ndarray:
        """Gust force at time t (call with non-decreasing t)."""
        while t >= self.t_next:
            self.active.append(self._new_gust(self.t_next))
            self.t_next += self._interval()
        self._f[:] = self.mean
        keep = []
        for t0, dur, peak in self.active:
            x = (t - t0) / dur
            if x < 1.0:
                self._f += 0.5 * (1.0 - math.cos(2.0 * math.pi * x)) * peak
                keep.append((t0, dur, peak))
        self.active = keep
        return self._f
