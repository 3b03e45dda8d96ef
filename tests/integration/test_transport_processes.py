"""Separate processes on 127.0.0.1 exchange commands and feedbacks through the real transport:
peer-to-peer and client-router-client. Scouting is off; endpoints are explicit."""

import json
import select
import signal
import socket
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.integration
TELEOP = [sys.executable, "-m", "teleop.cli"]


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A child process that announced readiness on stdout; stopped with SIGINT, then SIGKILL."""

    def __init__(self, args, ready_text, timeout=20.0):
        self.p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            r, _, _ = select.select([self.p.stdout], [], [], 0.2)
            if r:
                line = self.p.stdout.readline()
                if ready_text in line:
                    return
                if not line and self.p.poll() is not None:
                    break
        self.stop()
        raise RuntimeError(f"{args} not ready: {self.p.stderr.read()}")

    def stop(self, timeout=10.0):
        """SIGINT and wait for a clean exit; returns (returncode, seconds taken, stdout rest)."""
        t0 = time.monotonic()
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
        try:
            out, _ = self.p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            out, _ = self.p.communicate()
        return self.p.returncode, time.monotonic() - t0, out


def run_client(zenoh_args, count=1000):
    args = [*TELEOP, "ping", *zenoh_args, "--count", str(count), "--rate", "0", "--json"]
    res = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def check_report(out, count=1000):
    assert out["sent"] == count
    assert out["received"] >= count - 5  # loopback: at most a handful dropped by the DROP policy
    assert out["decode_errors"] == 0
    rep = out["report"]
    assert rep["samples"] >= min(out["received"], 1000) - 5
    assert 0 < rep["rtt_min"] <= rep["rtt_p50"] <= rep["rtt_p99"] <= rep["rtt_max"] < 1.0
    # same host, same monotonic clock: the true offset is 0, and the estimate is within its bound
    assert abs(rep["offset"]) <= rep["asymmetry_bound"] + 1e-4
    # one-way delays are non-negative within the bound; every sample's up + down is its round trip, so
    # (with >= 98 % of samples at or under both p99s) the RTT median is at most the sum of the p99s and
    # neither one-way median exceeds the RTT tail. (Medians do not add: up_p50 + down_p50 = rtt_p50
    # holds only while the delays are tight, and not on a loaded machine.)
    assert rep["up_p50"] >= -rep["asymmetry_bound"] and rep["down_p50"] >= -rep["asymmetry_bound"]
    assert rep["rtt_p50"] <= rep["up_p99"] + rep["down_p99"] + 1e-6
    assert max(rep["up_p50"], rep["down_p50"]) <= rep["rtt_p99"] + rep["asymmetry_bound"] + 1e-6


def test_peer_to_peer_1000_commands_and_feedbacks():
    ep = f"tcp/127.0.0.1:{free_port()}"
    server = Proc([*TELEOP, "ping", "--serve", "--listen", ep, "--json"], "serving")
    try:
        out = run_client(["--connect", ep])
    finally:
        rc, dt, srv_out = server.stop()
    check_report(out)
    assert rc == 0 and dt < 5.0  # clean, prompt exit with the session closed
    srv = json.loads(srv_out.strip().splitlines()[-1])
    assert srv["answered"] >= out["received"]
    assert srv["report"]["samples"] >= 500  # the server sees the link too (window of 512)


def test_client_router_client():
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = Proc([*TELEOP, "router", "--listen", ep], "teleop router")
    try:
        server = Proc([*TELEOP, "ping", "--serve", "--mode", "client", "--connect", ep, "--json"], "serving")
        try:
            out = run_client(["--mode", "client", "--connect", ep])
        finally:
            server.stop()
    finally:
        rc, dt, _ = router.stop()
    check_report(out)
    assert rc == 0 and dt < 5.0
