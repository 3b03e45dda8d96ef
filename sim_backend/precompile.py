"""``teleop precompile``: compile (or load) every numerical kernel once, into numba's on-disk cache.

The kernels (``teleop.jit.kernel``) compile on first use and are cached on disk (``teleop.jit.CACHE_DIR``).
A fresh install would otherwise compile inside whichever station starts first, and two stations started
together would both compile. Building the in-process lockstep runs every
class's constructor (each calls its kernels once) and a few ticks of the closed loop, so afterwards a
station only loads cached machine code. ``teleop demo`` and the test suite call :func:`precompile`
first; deploy/README.md tells operators to run ``teleop precompile`` once after installing.
"""

from __future__ import annotations

import argparse
import re
import shutil
import time


def precompile(ticks: int = 20) -> float:
    """Build the lockstep closed loop (default scenario) and run ``ticks`` 1 kHz ticks; returns seconds taken."""
    t0 = time.perf_counter()
    from sim_backend.lockstep import build_lockstep

    ls = build_lockstep("push_and_slide", "push_and_slide")
    ls.record_truth = False
    for _ in range(ticks):
        ls.tick()
    return time.perf_counter() - t0


def _cmd(args: argparse.Namespace) -> int:
    from teleop.jit import CACHE_DIR, CACHE_PREFIX

    if not any(CACHE_DIR.rglob("*.nbi")):
        print(f"teleop precompile: compiling the numerical kernels into {CACHE_DIR} "
              "(once after an install or a change of a kernel module; ~30 s)", flush=True)
    dt = precompile()
    print(f"teleop precompile: kernels compiled or loaded from the cache in {dt:.2f} s")
    stale = [d for d in CACHE_DIR.parent.iterdir()
             if d != CACHE_DIR and d.is_dir() and re.fullmatch(re.escape(CACHE_PREFIX) + "[0-9a-f]{16}", d.name)]
    for d in stale:  # caches of earlier kernel sources (teleop.jit.kernel_fingerprint): never used again
        shutil.rmtree(d, ignore_errors=True)
    if stale:
        print(f"teleop precompile: removed {len(stale)} cache(s) of earlier kernel sources")
    import schemas
    from teleop.inbox import RECEIVER

    print(f"teleop precompile: message path: codec {schemas.FAST_CODEC}, inbox receiver {RECEIVER} "
          "(c = compiled; python = no C compiler at install, or disabled by environment)")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("precompile", help="compile the numerical kernels into the on-disk cache")
    p.set_defaults(func=_cmd)


if __name__ == "__main__":
    raise SystemExit(_cmd(argparse.Namespace()))
