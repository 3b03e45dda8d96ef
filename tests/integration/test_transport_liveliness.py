"""Liveliness: when a station process dies (SIGKILL) or freezes (SIGSTOP), the other side's Presence
reports it gone. Measured here on loopback with the 1 s lease of our configs:
SIGKILL is seen as soon as the kernel closes the socket (well under 0.5 s); a frozen process is
dropped by lease expiry (about 1 s, bounded by lease + one keep-alive period)."""

import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from teleop.transport import Transport, ZenohConfig

pytestmark = pytest.mark.integration
ROLE = "ping-server"


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _spawn_peer(ep):
    args = [sys.executable, "-m", "teleop.cli", "ping", "--serve", "--connect", ep, "--lease", "1.0"]
    return subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _time_to_loss(sig):
    ep = f"tcp/127.0.0.1:{free_port()}"
    with Transport(ZenohConfig(listen=(ep,), lease_s=1.0), "vehicle0", "observer") as t:
        pres = t.presence()
        proc = _spawn_peer(ep)
        try:
            assert pres.wait(ROLE, True, 20.0), "peer never became alive"
            t0 = time.monotonic_ns()
            os.kill(proc.pid, sig)
            assert pres.wait(ROLE, False, 10.0), "loss never detected"
            return (pres.changed_ns(ROLE) - t0) * 1e-9
        finally:
            proc.kill()
            proc.wait(10)


def test_sigkill_is_noticed_promptly():
    dt = _time_to_loss(signal.SIGKILL)
    print(f"SIGKILL -> liveliness lost after {dt * 1e3:.1f} ms")
    assert 0.0 <= dt < 0.5


def test_frozen_peer_is_dropped_by_lease_expiry():
    dt = _time_to_loss(signal.SIGSTOP)
    print(f"SIGSTOP -> liveliness lost after {dt * 1e3:.1f} ms (lease 1 s)")
    assert 0.5 <= dt < 2.5
