"""Benchmark: one full AerialCore.step (p50/p99) on the qpsolvers+clarabel path and the fast path.

Both cores see the same closed-loop trajectory (an ideal rigid body flown by the fast core through a
velocity-command profile with a sustained push, so both filters are exercised); their thrust, tilt and
feedback outputs are checked to agree within 1e-6 on every step. Prints a table and writes JSON.

    python benchmarks/bench_aerial.py [--quick] [--steps N] [--json out.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from aerial_station.core import AerialCore
from aerial_station.params import AerialCoreParams
from aerial_station.vehicle import VehicleParams
from teleop.lie import GRAVITY, exp_so3


class _Plant:
    """Ideal rigid body, semi-implicit Euler at 1 kHz (benchmark driver only)."""

    def __init__(self, v: VehicleParams):
        self.m, self.J = v.mass, np.array(v.inertia)
        self.p, self.v, self.R, self.Om = np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3)
        self.f_ext = np.zeros(3)

    def step(self, w, dt):
        a = (self.R @ w[:3] + self.f_ext) / self.m
        a[2] -= GRAVITY
        self.v = self.v + dt * a
        self.p = self.p + dt * self.v
        self.Om = self.Om + dt * (w[3:] - np.cross(self.Om, self.J * self.Om)) / self.J
        self.R = self.R @ exp_so3(dt * self.Om)


def command(k: int) -> np.ndarray:
    t = k * 0.005
    return np.array([0.3 * np.sin(0.5 * t), 0.2 * np.sin(0.3 * t), 0.1 * np.sin(0.7 * t), 0.0, 0.0,
                     0.3 * np.sin(0.2 * t)])


def run(steps: int, compare: bool) -> dict:
    v = VehicleParams()
    cores = {"fast": AerialCore(v)}
    if compare:
        cores["clarabel"] = AerialCore(v, dataclasses.replace(AerialCoreParams(), solver="clarabel"))
    times = {k: np.zeros(steps) for k in cores}
    plant = _Plant(v)
    worst = 0.0
    counts = {"interaction_active": 0, "saturation_active": 0, "saturation_infeasible_clarabel": 0}
    for k in range(steps):
        plant.f_ext[0] = 8.0 if (k // 1000) % 2 == 1 else 0.0  # sustained pushes (5 s on, 5 s off)
        xi_c = command(k)
        outs = {}
        for name, core in cores.items():
            t0 = time.perf_counter_ns()
            o = core.step(plant.p, plant.v, plant.R, plant.Om, xi_c, True)
            times[name][k] = (time.perf_counter_ns() - t0) * 1e-3
            outs[name] = (o.thrust.copy(), o.tilt.copy(), o.feedback_world.copy())
            if name == "clarabel" and not o.diag.saturation_feasible:
                counts["saturation_infeasible_clarabel"] += 1
        d = cores["fast"].diag
        counts["interaction_active"] += d.interaction_active
        counts["saturation_active"] += d.saturation_active
        if compare:
            a, b = outs["fast"], outs["clarabel"]
            worst = max(worst, *(float(np.abs(x - y).max()) for x, y in zip(a, b, strict=True)))
        w = cores["fast"].alloc.rotors_to_wrench(outs["fast"][0], outs["fast"][1])
        for _ in range(5):
            plant.step(w, 0.001)
    res = {"steps": steps, "max_abs_difference": worst if compare else None, **counts}
    for name, t in times.items():
        t = t[10:]  # drop warm-up
        res[name] = {"p50_us": float(np.percentile(t, 50)), "p99_us": float(np.percentile(t, 99)),
                     "max_us": float(t.max()), "mean_us": float(t.mean())}
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2,000 steps instead of 10,000")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--no-compare", action="store_true", help="time the fast path only")
    ap.add_argument("--json", type=Path, default=Path("benchmarks/bench_aerial.json"))
    args = ap.parse_args(argv)
    steps = args.steps or (2000 if args.quick else 10000)
    res = run(steps, compare=not args.no_compare)
    print(f"AerialCore.step over {steps} steps (interaction active {res['interaction_active']}, "
          f"saturation active {res['saturation_active']})")
    print(f"{'path':<10} {'p50 [us]':>10} {'p99 [us]':>10} {'max [us]':>10}")
    for name in ("fast", "clarabel"):
        if name in res:
            r = res[name]
            print(f"{name:<10} {r['p50_us']:>10.1f} {r['p99_us']:>10.1f} {r['max_us']:>10.1f}")
    ok = True
    if res["max_abs_difference"] is not None:
        ok = res["max_abs_difference"] <= 1e-6
        print(f"max |fast - clarabel| over thrust/tilt/feedback: {res['max_abs_difference']:.2e} "
              f"({'OK' if ok else 'MISMATCH'} at 1e-6)")
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(res, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
