"""Recorder cost in the caller (record_message / record_signals, p50/p99 us) and writer throughput.

    python benchmarks/bench_recorder.py [--cycles 3000] [--rate 1000] [--n 20000] [--out bench.json]

Caller cost is timed per call with perf_counter_ns (timer overhead subtracted) in a loop paced by
WallClock while the writer thread runs concurrently, as in a station; a no-op row gives the machine's
noise floor (on a shared machine the max is set by the OS scheduler, not by the recorder).
Throughput: enqueue a burst, then time until ``close()`` has
written everything (serialisation + chunk compression + file I/O).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import msgpack
import numpy as np

from teleop.clock import WallClock
from teleop.recorder import Recorder, RecorderConfig

TWIST = msgpack.packb(
    {"v": 1, "seq": 123456, "t_send_ns": 1_700_000_000_000_000_000, "xi_world": [0.1] * 6, "mode": "engaged"}
)


def _signals() -> dict:
    """A typical aerial-station signal sample (~8 fields, 40 numbers)."""
    return {
        "p_world": np.zeros(3),
        "p_d_world": np.zeros(3),
        "w_filt_world": np.zeros(6),
        "thrust": np.full(6, 5.0),
        "tilt": np.zeros(6),
        "T_max": 10.0,
        "qp_fallback": False,
        "work_s": 0.0012,
    }


def _timer_overhead_ns(n: int = 20000) -> float:
    pc = time.perf_counter_ns
    d = [0] * n
    for i in range(n):
        a = pc()
        d[i] = pc() - a
    return float(np.median(d))


def _caller_cost(kind: str, n: int, rate_hz: float, tmp: Path, overhead: float) -> dict:
    """Per-call cost in a loop paced by WallClock at ``rate_hz`` while the writer runs concurrently.

    ``noop`` times an empty call with no recorder: the machine's own noise floor.
    """
    sig = _signals()
    pc = time.perf_counter_ns
    d = [0] * n
    rec = Recorder(tmp / f"caller_{kind}.mcap")
    if kind == "message":
        f, args = rec.record_message, ("omniteleop/hex1/cmd/twist", TWIST, None)
    elif kind == "signals":
        f, args = rec.record_signals, ("aerial/signals", sig, None)
    else:
        rec.close()
        f, args = (lambda *a: None), ()
    clock = WallClock(1.0 / rate_hz)
    for i in range(n):
        clock.wait()
        a = pc()
        f(*args)
        d[i] = pc() - a
    st = rec.close()
    us = (np.asarray(d, dtype=float) - overhead) * 1e-3
    p50, p99, p999, pmax = (float(x) for x in np.percentile(us, [50, 99, 99.9, 100]))
    return {
        "case": f"record_{kind}" if kind != "noop" else "noop (noise floor)",
        "n": n,
        "rate_hz": rate_hz,
        "p50_us": p50,
        "p99_us": p99,
        "p999_us": p999,
        "max_us": pmax,
        "dropped": st.dropped if kind != "noop" else 0,
    }


def _throughput(kind: str, n: int, tmp: Path, compression: str) -> dict:
    sig = _signals()
    path = tmp / f"tp_{kind}_{compression}.mcap"
    rec = Recorder(path, RecorderConfig(queue_size=n + 1, compression=compression))
    t0 = time.perf_counter()
    for i in range(n):
        if kind == "message":
            rec.record_message("omniteleop/hex1/cmd/twist", TWIST, i)
        else:
            rec.record_signals("aerial/signals", sig, i)
    t_enq = time.perf_counter() - t0
    st = rec.close(timeout_s=600)
    dt = time.perf_counter() - t0
    return {
        "case": f"write_{kind}_{compression}",
        "n": n,
        "samples_per_s": st.written / dt,
        "enqueue_s": t_enq,
        "total_s": dt,
        "file_bytes": path.stat().st_size,
        "dropped": st.dropped,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000, help="samples per throughput case")
    ap.add_argument("--cycles", type=int, default=3000, help="paced cycles per caller-cost case")
    ap.add_argument("--rate", type=float, default=1000.0, help="caller loop rate [Hz]")
    ap.add_argument("--out", type=Path, default=None, help="write results as JSON here")
    args = ap.parse_args(argv)
    overhead = _timer_overhead_ns()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        kinds = ("noop", "message", "signals")
        caller = [_caller_cost(k, args.cycles, args.rate, tmp, overhead) for k in kinds]
        writer = [_throughput(k, args.n, tmp, c) for k in ("message", "signals") for c in ("zstd", "none")]
    print(
        f"caller cost at {args.rate:.0f} Hz, {args.cycles} cycles"
        f" (timer overhead {overhead:.0f} ns subtracted)"
    )
    print(f"{'case':<24}{'p50 us':>9}{'p99 us':>9}{'p99.9 us':>10}{'max us':>10}{'dropped':>9}")
    for r in caller:
        print(
            f"{r['case']:<24}{r['p50_us']:>9.2f}{r['p99_us']:>9.2f}{r['p999_us']:>10.1f}"
            f"{r['max_us']:>10.1f}{r['dropped']:>9}"
        )
    print(f"\nwriter throughput, n={args.n}")
    print(f"{'case':<24}{'samples/s':>11}{'total s':>9}{'kB':>9}{'dropped':>9}")
    for r in writer:
        print(
            f"{r['case']:<24}{r['samples_per_s']:>11.0f}{r['total_s']:>9.2f}"
            f"{r['file_bytes'] / 1e3:>9.0f}{r['dropped']:>9}"
        )
    if args.out:
        meta = {
            "python": sys.version.split()[0],
            "machine": platform.machine(),
            "timer_overhead_ns": overhead,
        }
        args.out.write_text(json.dumps({"meta": meta, "caller": caller, "writer": writer}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
