"""Zenoh peers in two namespaces across the emulated link (explicit endpoints, scouting off)."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

from teleop.netem import two_hosts

pytestmark = [pytest.mark.integration, pytest.mark.usefixtures("netns_ok")]
SCRIPT = str(Path(__file__).with_name("zenoh_pingpong.py"))


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def _pingpong(net, proto: str, count: int, congestion: str = "block") -> dict:
    """Echo `count` messages at 200 Hz. Default `block`: zenoh never discards at the sender, so every
    loss is the link's (with `drop` a loaded machine also loses messages in zenoh's transmit queue)."""
    endpoint = f"{proto}/{net.b.addr}:7447"
    cc = ["--congestion", congestion]
    pong = net.b.popen([sys.executable, SCRIPT, "pong", "--listen", endpoint, *cc],
                       stdout=subprocess.PIPE, text=True)
    assert pong.stdout.readline().strip() == "READY"
    out = net.a.run([sys.executable, SCRIPT, "ping", "--connect", endpoint, "--count", str(count), *cc],
                    timeout=90)
    result = json.loads(out.stdout.splitlines()[-1])
    assert result["ready"], f"zenoh {proto} session over the emulated link never came up"
    return result


def test_zenoh_rtt_is_twice_the_injected_one_way_delay():
    with two_hosts(delay_ms=20) as net:
        r = _pingpong(net, "tcp", count=200)
    rtt = r["rtt_ms"]
    print(f"zenoh tcp, 20 ms one-way: median RTT {statistics.median(rtt):.1f} ms, min {min(rtt):.1f} ms")
    assert r["received"] == 200
    assert min(rtt) >= 40.0 - 0.5
    assert -2.0 < statistics.median(rtt) - 40.0 < 8.0  # scheduling only adds latency (see conftest)


def test_tcp_vs_udp_endpoints_at_one_percent_loss():
    """Finding recorded in deploy/README.md: at 1% loss each way, reliable TCP (with blocking congestion
    control, so zenoh discards nothing) delivers everything but head-of-line blocking stretches the tail;
    UDP (best effort) drops ~2% of round trips and keeps the rest at the propagation delay.

    Judged by percentiles, not the maximum: a process on the path stalled by CPU starvation holds the
    messages sent during the stall and those in flight when it starts (1% of this run per 30 ms). With
    the forwarder stopped during the UDP run, measured: 50 ms -> UDP max 95-98 ms, p99 84-87 ms;
    200 ms -> p95 128-144 ms, p90 50 ms; 300 ms -> p90 105-113 ms. So UDP is judged by its p90, which
    only a single stall beyond ~250 ms moves (the p95 breaks at ~150 ms)."""
    results = {}
    for proto in ("tcp", "udp"):
        with two_hosts(delay_ms=20, jitter_ms=5, loss=0.01, seed=1) as net:
            results[proto] = _pingpong(net, proto, count=600)
    for proto, r in results.items():
        rtt = r["rtt_ms"]
        print(f"zenoh {proto}: delivered {r['received']}/{r['sent']}, median {statistics.median(rtt):.1f} ms, "
              f"p90 {_pct(rtt, 0.90):.1f} ms, p99 {_pct(rtt, 0.99):.1f} ms, max {max(rtt):.1f} ms")
    tcp, udp = results["tcp"], results["udp"]
    assert tcp["received"] == tcp["sent"]  # TCP retransmits every loss
    assert 0.9 * udp["sent"] <= udp["received"] < udp["sent"]  # ~2% of round trips lost (1% each way)
    udp_p90 = _pct(udp["rtt_ms"], 0.90)
    # UDP never waits for a retransmission (which would add >= one 40 ms RTT): its bulk stays within
    # the propagation delay 2 x (20 + 5) ms plus a 30 ms scheduling margin (measured p90 47.3-47.7 ms)
    assert udp_p90 < 2 * (20 + 5) + 30
    # TCP's tail is stretched far past that: each lost segment holds the messages behind it (head-of-line
    # blocking) until its retransmission, one or more RTTs later (measured TCP p99 98-163 ms)
    assert _pct(tcp["rtt_ms"], 0.99) > udp_p90


def test_link_cut_longer_than_the_lease_then_restore_resumes_delivery():
    """Lease 1 s (as in the deploy configs): a 2.5 s cut closes the session; after restore the
    connecting peer re-establishes it (retry every 0.2-0.4 s here) and messages flow again."""
    with two_hosts(delay_ms=10) as net:
        endpoint = f"tcp/{net.b.addr}:7447"
        lease = ["--lease-ms", "1000"]
        pong = net.b.popen([sys.executable, SCRIPT, "pong", "--listen", endpoint, *lease],
                           stdout=subprocess.PIPE, text=True)
        assert pong.stdout.readline().strip() == "READY"
        ping = net.a.popen([sys.executable, SCRIPT, "ping", "--connect", endpoint, *lease, "--count", "700",
                            "--interval", "0.01"], stdout=subprocess.PIPE, text=True)
        assert ping.stdout.readline().strip() == "STREAMING"
        time.sleep(1.5)
        cut_at = time.monotonic()
        net.cut()
        cut_done = time.monotonic()  # the forwarder has acknowledged the cut: it drops everything now
        time.sleep(2.5)
        restored_at = time.monotonic()
        net.restore()
        out, _ = ping.communicate(timeout=60)
    r = json.loads(out.splitlines()[-1])
    sent_at, recv_at = r["sent_at"], r["recv_at"]  # per echoed message, monotonic (same clock as here)
    # Judged by send time: a message put after the cut took effect cannot cross the link before the
    # restore. (Receipt stamps are taken in the ping's callback, so a ping process descheduled around
    # the cut stamps echoes that crossed before it late, inside the cut window.)
    leaked = [(s, t) for s, t in zip(sent_at, recv_at, strict=True) if s > cut_done and t < restored_at]
    after = [t for t in recv_at if t > restored_at]
    print(f"zenoh tcp, lease 1 s: {len(leaked)} messages sent during the 2.5 s cut echoed before restore, "
          f"first echo {(after[0] - restored_at) * 1000 if after else float('nan'):.0f} ms after restore, "
          f"{len(after)} after")
    assert sum(1 for t in recv_at if t < cut_at) > 50
    assert leaked == []
    assert len(after) > 100  # the session came back and the stream resumed
