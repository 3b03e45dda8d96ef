"""The loopback UDP impairment proxy (the no-root fallback): same model, measured on 127.0.0.1."""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys

import pytest
from conftest import assert_median_rtt

from teleop.netem import Impairment, UdpImpairProxy

PROBE = [sys.executable, "-m", "teleop.netem.probe"]


@pytest.fixture
def echo_port():
    """UDP echo server in its own process (so it does not share the GIL with the proxy thread)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([*PROBE, "echo", "--bind", "127.0.0.1", "--port", str(port)],
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "READY"
        yield port
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()


def ping(port: int, count: int, interval: float, wait: float = 2.0) -> dict:
    """The probe returns once every echo is in, so the long default wait costs time only on losses."""
    args = [*PROBE, "ping", "--host", "127.0.0.1", "--port", str(port), "--count", str(count),
            "--interval", str(interval), "--wait", str(wait)]
    return json.loads(subprocess.run(args, capture_output=True, text=True, check=True, timeout=60).stdout)


def test_proxy_delay_and_jitter(echo_port):
    with UdpImpairProxy(("127.0.0.1", echo_port), Impairment(delay_ms=20, jitter_ms=5, seed=1)) as proxy:
        r = ping(proxy.port, count=150, interval=0.01)
    assert r["received"] == 150
    assert_median_rtt(r["rtt_ms"], 40.0)
    assert min(r["rtt_ms"]) >= 30.0 - 0.5


def test_proxy_loss_cut_and_restore(echo_port):
    n, p = 600, 0.1
    with UdpImpairProxy(("127.0.0.1", echo_port)) as proxy:
        proxy.set(Impairment(loss=p, seed=3), direction="ab")
        lossy = ping(proxy.port, count=n, interval=0.002, wait=0.4)  # losses expected: short wait
        proxy.set(Impairment(delay_ms=5))
        proxy.cut()
        cut = ping(proxy.port, count=30, interval=0.005, wait=0.4)  # nothing may arrive: short wait
        proxy.restore()
        # 100 probes (0.5 s): a 200 ms stall catches < half of them, so the median stays put
        restored = ping(proxy.port, count=100, interval=0.005)
    assert abs(lossy["received"] - n * (1 - p)) < 4 * math.sqrt(n * p * (1 - p))
    assert cut["received"] == 0
    assert restored["received"] == 100
    assert_median_rtt(restored["rtt_ms"], 10.0)
