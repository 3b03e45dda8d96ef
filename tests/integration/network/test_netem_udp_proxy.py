"""The loopback UDP impairment proxy (the no-root fallback): same model, measured on 127.0.0.1."""

from __future__ import annotations

import math
import socket
import statistics
import threading

import pytest

from teleop.netem import Impairment, UdpImpairProxy
from teleop.netem.probe import ping


@pytest.fixture
def echo_port():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    stop = threading.Event()

    def serve():
        while not stop.is_set():
            try:
                data, peer = sock.recvfrom(65536)
            except TimeoutError:
                continue
            sock.sendto(data, peer)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    yield sock.getsockname()[1]
    stop.set()
    thread.join(timeout=2)
    sock.close()


def test_proxy_delay_and_jitter(echo_port):
    with UdpImpairProxy(("127.0.0.1", echo_port), Impairment(delay_ms=20, jitter_ms=5, seed=1)) as proxy:
        r = ping("127.0.0.1", proxy.port, count=150, interval=0.01, size=64, wait=0.5)
    assert r["received"] == 150
    assert abs(statistics.mean(r["rtt_ms"]) - 40.0) < 4.0
    assert min(r["rtt_ms"]) >= 30.0 - 0.5


def test_proxy_loss_cut_and_restore(echo_port):
    n, p = 600, 0.1
    with UdpImpairProxy(("127.0.0.1", echo_port)) as proxy:
        proxy.set(Impairment(loss=p, seed=3), direction="ab")
        lossy = ping("127.0.0.1", proxy.port, count=n, interval=0.002, size=64, wait=0.3)
        proxy.set(Impairment(delay_ms=5))
        proxy.cut()
        cut = ping("127.0.0.1", proxy.port, count=30, interval=0.005, size=64, wait=0.3)
        proxy.restore()
        restored = ping("127.0.0.1", proxy.port, count=30, interval=0.005, size=64, wait=0.3)
    assert abs(lossy["received"] - n * (1 - p)) < 4 * math.sqrt(n * p * (1 - p))
    assert cut["received"] == 0
    assert restored["received"] == 30
    assert abs(statistics.mean(restored["rtt_ms"]) - 10.0) < 4.0
