"""Fixtures for network tests: namespace capability check and UDP probe helpers."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys

import pytest

from teleop.netem import Network, can_use_netns

PROBE = [sys.executable, "-m", "teleop.netem.probe"]
ECHO_PORT = 9000


@pytest.fixture(scope="session")
def netns_ok() -> None:
    ok, reason = can_use_netns()
    if not ok:
        pytest.skip(f"cannot emulate hosts with namespaces here: {reason}")


def start_echo(net: Network, host: str = "b", port: int = ECHO_PORT) -> subprocess.Popen:
    """UDP echo server inside `host`; returns once it is bound. Killed by the network teardown."""
    proc = getattr(net, host).popen([*PROBE, "echo", "--port", str(port)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "READY"
    return proc


def udp_ping(net: Network, dest: str, *, src: str = "a", count: int = 100, interval: float = 0.01,
             size: int = 64, wait: float = 2.0, port: int = ECHO_PORT) -> dict:
    """Run the probe client in `src` against `dest` (an address) and return its JSON result.

    The probe returns as soon as every probe is echoed, so the long default `wait` only costs time
    when echoes are missing; it lets an exact `received == count` survive a stalled process (pass a
    shorter wait where losses are expected and the count is not checked exactly)."""
    args = [*PROBE, "ping", "--host", dest, "--port", str(port), "--count", str(count),
            "--interval", str(interval), "--size", str(size), "--wait", str(wait)]
    return json.loads(getattr(net, src).run(args).stdout)


# Scheduling on a shared 2-core machine can only make packets later, never earlier: the lower bound
# is tight (the configured delay is a floor), the upper bound leaves room for wake-up latency in the
# four processes on the path (forwarder both ways, echo, ping). Idle-machine overhead: ~1-2 ms.
EARLY_TOL_MS = 2.0
LATE_TOL_MS = 8.0


def assert_median_rtt(rtt_ms: list[float], expected_ms: float, late_tol_ms: float = LATE_TOL_MS) -> None:
    """The median RTT is the configured round trip to -2/+8 ms. The median, not the mean: one stall of
    a process on the path (CPU starvation) delays a run of consecutive probes (those sent during it and
    those in flight when it starts) by up to the stall length. That moves the mean by about stall x
    stalled fraction, but the median only while fewer than half the probes are caught, so probe for
    well over twice (stall + RTT): 60 probes at 10 ms cover a 200 ms stall at up to ~40 ms RTT."""
    median = statistics.median(rtt_ms)
    assert -EARLY_TOL_MS < median - expected_ms < late_tol_ms, f"median RTT {median:.2f} ms, expected {expected_ms}"
