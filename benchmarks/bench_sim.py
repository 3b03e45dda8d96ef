"""Physics step cost of the simulated vehicle + world (us per 1 kHz step, p50 / p99).

    python benchmarks/bench_sim.py [--quick] [--out results.json]

Cases: the bare vehicle hovering; each scenario's world with the vehicle hovering (no controller:
mismatch off, rotors at the hover trim); and a vehicle held against a wall (contact active every
step). Also reports the real-time factor of the physics alone (sim seconds per wall second).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time

import numpy as np

from sim_backend import SCENARIO_DIR, VehicleSim, VehicleSimConfig, WorldConfig
from sim_backend.world_config import PlaneConfig, PullConfig

NO_MISMATCH = ("mismatch.mass_scale=1.0", "mismatch.thrust_scale=1.0", "mismatch.battery_sag_per_min=0.0",
               "mismatch.com_offset_body=[0.0, 0.0, 0.0]", "mismatch.inertia_scale=[1.0, 1.0, 1.0]")


def wall_contact_sim() -> VehicleSim:
    wall = PlaneConfig(name="wall", point_world=(1.411, 0.0, 0.0), normal_world=(-1.0, 0.0, 0.0))
    push = PullConfig(direction_world=(1.0, 0.0, 0.0), force=5.0, point_body=(0.4, 0.0, 0.0), t_start=0.0,
                      ramp=0.1, hold=1e9)
    sim = VehicleSim(config=VehicleSimConfig(p0_world=(1.0, 0.0, 1.0)),
                     world=WorldConfig(planes=(wall, PlaneConfig(name="floor")), pulls=(push,)))
    sim.advance_to(0.5)  # settle onto the wall
    return sim


def cases() -> dict[str, callable]:
    out = {"vehicle_only": lambda: VehicleSim(),
           "vehicle_noise_latency": lambda: VehicleSim.from_scenario(
               SCENARIO_DIR / "free_flight.toml", sim_overrides=NO_MISMATCH)}
    for name in ("push_and_slide", "cart_pull", "plug_pull", "pick_and_place", "external_pull",
                 "wind_gusts"):
        out[name] = (lambda n=name: VehicleSim.from_scenario(SCENARIO_DIR / f"{n}.toml",
                                                             sim_overrides=NO_MISMATCH))
    out["wall_contact_active"] = wall_contact_sim
    return out


def measure(sim: VehicleSim, steps: int) -> np.ndarray:
    times = np.empty(steps)
    clock = time.perf_counter_ns
    step = sim.step
    for _ in range(min(200, steps)):  # warm-up
        step()
    for i in range(steps):
        t0 = clock()
        step()
        times[i] = clock() - t0
    return times * 1e-3  # us


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2000 steps per case instead of 20000")
    ap.add_argument("--out", help="write the results as JSON to this path")
    args = ap.parse_args(argv)
    steps = 2000 if args.quick else 20000
    rows = []
    for name, make in cases().items():
        sim = make()
        us = measure(sim, steps)
        rows.append({"case": name, "steps": steps, "p50_us": float(np.percentile(us, 50)),
                     "p99_us": float(np.percentile(us, 99)), "mean_us": float(us.mean()),
                     "realtime_factor": float(sim.dt * 1e6 / us.mean())})
    print(f"{'case':24s} {'p50 [us]':>9s} {'p99 [us]':>9s} {'mean [us]':>10s} {'x realtime':>11s}")
    for r in rows:
        print(f"{r['case']:24s} {r['p50_us']:9.1f} {r['p99_us']:9.1f} {r['mean_us']:10.1f} "
              f"{r['realtime_factor']:11.1f}")
    if args.out:
        meta = {"python": sys.version.split()[0], "machine": platform.machine(), "numpy": np.__version__,
                "physics_rate_hz": 1000.0}
        with open(args.out, "w") as fh:
            json.dump({"benchmark": "sim_step", "meta": meta, "results": rows}, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
