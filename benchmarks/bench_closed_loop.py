"""Real-time factor of the full closed loop in one process (issue 4): both stations' cores + both
simulations at 1 kHz physics / 200 Hz aerial control / 1 kHz master device loop, no network.

    python benchmarks/bench_closed_loop.py [--quick] [--out results.json]

Runs the lockstep runner on push_and_slide with the scripted push (free flight, contact, slide) and
reports sim seconds per wall second, plus the per-tick cost split into the master side (core + arm sim)
and the aerial side (station + core + vehicle sim), measured side by side in the same run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from sim_backend.lockstep import build_lockstep

TARGET_RTF = 10.0


def run(duration_s: float) -> dict:
    ls = build_lockstep("push_and_slide", "push_and_slide")
    ls.record_truth = False
    ls.log = None
    ls.aerial.signals = None
    ls.master.signals = None
    n = round(duration_s * 1000)
    master_ns = np.zeros(n)
    aerial_ns = np.zeros(n // 5 + 1)
    t_start = time.perf_counter()
    cpu_start = time.process_time()
    pc = time.perf_counter_ns
    for k in range(n):
        ls.net.deliver(k * 1_000_000)
        if k > 0:
            ls.master_clock.advance()
        t0 = pc()
        ls.master.step()
        ls.arm.step()
        master_ns[k] = pc() - t0
        if k % 5 == 0:
            if k > 0:
                ls.aerial_clock.advance()
            t0 = pc()
            ls.aerial.step()
            aerial_ns[k // 5] = pc() - t0
        t0 = pc()
        ls.sim.step()
        aerial_ns[k // 5] += pc() - t0  # vehicle physics counted on the aerial side
        ls.k += 1
    wall = time.perf_counter() - t_start
    cpu = time.process_time() - cpu_start  # excludes time the (shared) machine gave to others
    us = lambda a: {"p50": float(np.percentile(a, 50) / 1e3), "p99": float(np.percentile(a, 99) / 1e3)}
    return {
        "sim_s": duration_s, "wall_s": wall, "real_time_factor": duration_s / wall, "target_rtf": TARGET_RTF,
        "cpu_s": cpu, "real_time_factor_cpu": duration_s / cpu,
        "master_tick_us": us(master_ns), "aerial_period_plus_physics_us": us(aerial_ns),
        "master_share": float(master_ns.sum() / (master_ns.sum() + aerial_ns.sum())),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="4 s of simulated time instead of 16 s")
    ap.add_argument("--out", help="write the results as JSON to this path")
    args = ap.parse_args(argv)
    r = run(4.0 if args.quick else 16.0)
    print(f"closed loop (lockstep, push_and_slide, {r['sim_s']:.0f} s simulated)")
    print(f"  real-time factor       {r['real_time_factor']:6.2f} x   (target >= {TARGET_RTF:.0f} x)")
    print(f"  real-time factor (cpu) {r['real_time_factor_cpu']:6.2f} x   (sim s per process CPU s)")
    print(f"  master tick (1 kHz)    p50 {r['master_tick_us']['p50']:7.1f} us  p99 {r['master_tick_us']['p99']:7.1f} us"
          "  (core + arm sim)")
    a = r["aerial_period_plus_physics_us"]
    print(f"  aerial 5 ms period     p50 {a['p50']:7.1f} us  p99 {a['p99']:7.1f} us"
          "  (station + core + 5 physics steps)")
    print(f"  master share of CPU    {100 * r['master_share']:5.1f} %")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(r, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
