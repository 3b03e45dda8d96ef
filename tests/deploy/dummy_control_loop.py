"""A stand-in for a station control loop under the notify harness (a script, not a test module).

  python dummy_control_loop.py --run-s 1.0 --then hang|exit|ignore-abort-hang [--no-ready]
                                [--ready-after-s 2.0]

Optionally spends `--ready-after-s` in a silent start-up (no notification at all), sends READY=1
(unless --no-ready), runs a 200 Hz loop that pings the watchdog through teleop.sdnotify, then hangs
(stops pinging) or exits cleanly after sending STOPPING=1.
"""

from __future__ import annotations

import argparse
import signal
import time

from teleop.sdnotify import SdNotifier, WatchdogPacer


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--run-s", type=float, default=1.0)
    parser.add_argument("--then", choices=["hang", "exit", "ignore-abort-hang"], default="hang")
    parser.add_argument("--no-ready", action="store_true")
    parser.add_argument("--ready-after-s", type=float, default=0.0)
    args = parser.parse_args()
    if args.then == "ignore-abort-hang":
        signal.signal(signal.SIGABRT, signal.SIG_IGN)
    notifier = SdNotifier.from_env()
    pacer = WatchdogPacer(notifier)
    time.sleep(args.ready_after_s)  # a slow start-up: no READY=1, no pings
    if not args.no_ready:
        notifier.ready("disengaged")
    start = time.monotonic()
    period = 1 / 200
    k = 0
    while time.monotonic() - start < args.run_s:
        k += 1
        pacer.tick(time.monotonic())
        time.sleep(max(0.0, start + k * period - time.monotonic()))
    if args.then == "exit":
        notifier.stopping("clean exit")
        return
    notifier.status("hung")
    while True:  # the loop is stuck: no more pings
        time.sleep(3600)


if __name__ == "__main__":
    main()
