"""The emulated link between two (or three) namespaces measured from the outside with UDP probes.

Tolerances: the userspace forwarder and the probe are Python processes on a shared 2-core machine; on
an idle machine they add ~1-2 ms to a round trip (measured: 20+-5 ms each way -> mean RTT 41.9 ms).
Means are checked to -2/+8 ms of the request (scheduling only adds latency; see conftest), minima
against the hard floor (no packet can arrive before its configured delay), loss counts against
4-sigma binomial bounds.
"""

from __future__ import annotations

import math
import statistics
import subprocess

import pytest
from conftest import assert_mean_rtt, start_echo, udp_ping

from teleop.netem import NetnsError, three_hosts, two_hosts
from teleop.netem.netns import list_ns, pids_in

pytestmark = [pytest.mark.integration, pytest.mark.usefixtures("netns_ok")]


def _inversions(order: list[int]) -> int:
    return sum(1 for x, y in zip(order, order[1:], strict=False) if y < x)


def test_delay_with_jitter_matches_the_request():
    with two_hosts(delay_ms=20, jitter_ms=5, seed=7) as net:
        start_echo(net)
        r = udp_ping(net, net.b.addr, count=200, interval=0.01)
    rtt = r["rtt_ms"]
    assert r["received"] == 200
    assert_mean_rtt(rtt, 40.0)
    assert min(rtt) >= 30.0 - 0.5  # 2 x (20 - 5) ms: nothing beats the configured minimum
    # sum of two uniform +-5 ms delays has std 5*sqrt(2/3) = 4.1 ms; scheduling noise only widens it
    assert 2.5 < statistics.pstdev(rtt) < 8.0


def test_loss_is_within_binomial_bounds_and_counted():
    n, p = 1000, 0.10
    with two_hosts(seed=5) as net:
        net.set(loss=p, direction="ab")
        start_echo(net)
        r = udp_ping(net, net.b.addr, count=n, interval=0.002)
        stats = net.stats()["ab"]
    assert abs(r["received"] - n * (1 - p)) < 4 * math.sqrt(n * p * (1 - p)), r["received"]
    assert stats["ba"]["loss"] == 0
    assert stats["ab"]["loss"] >= n - r["received"]


def test_cut_delivers_nothing_and_restore_resumes():
    with two_hosts(delay_ms=5) as net:
        start_echo(net)
        assert udp_ping(net, net.b.addr, count=20)["received"] == 20
        net.cut()
        cut = udp_ping(net, net.b.addr, count=50, wait=0.3)
        assert net.stats()["ab"]["ab"]["cut"] >= 50
        net.restore()
        restored = udp_ping(net, net.b.addr, count=50)
    assert cut["received"] == 0
    assert restored["received"] == 50
    assert_mean_rtt(restored["rtt_ms"], 10.0)  # the pre-cut delay is back


def test_impairment_changes_at_run_time():
    with two_hosts(delay_ms=5) as net:
        start_echo(net)
        before = udp_ping(net, net.b.addr, count=30)
        net.set(delay_ms=50)
        after = udp_ping(net, net.b.addr, count=30)
    assert_mean_rtt(before["rtt_ms"], 10.0)
    assert_mean_rtt(after["rtt_ms"], 100.0)
    assert min(after["rtt_ms"]) >= 100.0 - 0.5


def test_rate_limit_spreads_a_burst():
    # 40 datagrams of 1250 B payload (1278 B IP packets) at 1 Mbit/s take >= 40 x 10.2 ms on the wire
    with two_hosts(rate_kbit=1000) as net:
        start_echo(net)
        r = udp_ping(net, net.b.addr, count=40, interval=0.0, size=1250, wait=1.0)
    assert r["received"] == 40
    span = r["last_recv"] - r["first_send"]
    assert 0.40 <= span < 1.5, span


def test_reordering_only_when_asked():
    with two_hosts(delay_ms=10, jitter_ms=8, seed=9) as net:
        start_echo(net)
        fifo = udp_ping(net, net.b.addr, count=300, interval=0.002)
        net.set(keep_order=False)
        jittered = udp_ping(net, net.b.addr, count=300, interval=0.002)
        net.set(keep_order=True, jitter_ms=0, reorder=0.25)
        reordered = udp_ping(net, net.b.addr, count=300, interval=0.002)
    assert _inversions(fifo["order"]) == 0
    assert _inversions(jittered["order"]) > 10
    assert _inversions(reordered["order"]) > 10


def test_three_hosts_route_through_r_over_two_impaired_links():
    with three_hosts(delay_ms=10) as net:
        start_echo(net, "b")
        start_echo(net, "r")
        to_r = udp_ping(net, net.r.addrs[0], count=30)
        to_b = udp_ping(net, net.b.addr, count=30)
        net.cut(link="rb")
        cut_b = udp_ping(net, net.b.addr, count=20, wait=0.3)
        still_r = udp_ping(net, net.r.addrs[0], count=20)
    assert net.b.addr == "10.231.2.1" and net.r.addrs == ["10.231.1.2", "10.231.2.2"]
    assert_mean_rtt(to_r["rtt_ms"], 20.0)
    assert_mean_rtt(to_b["rtt_ms"], 40.0)  # two links each way
    assert cut_b["received"] == 0 and still_r["received"] == 20


def test_teardown_removes_namespaces_processes_and_forwarder_even_on_error():
    with pytest.raises(RuntimeError, match="boom"):
        with two_hosts() as net:
            sleeper = net.a.popen(["sleep", "600"])
            orphan = net.b.popen(["sh", "-c", "sleep 600 & wait"], stdout=subprocess.DEVNULL)
            names = [net.a.ns, net.b.ns]
            forwarder = net.links["ab"].proc
            raise RuntimeError("boom")
    assert sleeper.poll() is not None and orphan.poll() is not None
    assert forwarder.poll() is not None
    assert not set(names) & set(list_ns())
    assert all(pids_in(n) == [] for n in names)


def test_run_reports_failures_clearly():
    with two_hosts() as net:
        with pytest.raises(NetnsError, match="exited 3"):
            net.a.run(["sh", "-c", "exit 3"])
        with pytest.raises(KeyError, match="no link"):
            net.cut(link="xy")


def test_auto_backend_falls_back_to_userspace_without_netem():
    from teleop.netem import netem_available

    with two_hosts() as net:
        assert net.backend == ("netem" if netem_available() else "userspace")
    with two_hosts(backend="userspace") as net:
        assert net.backend == "userspace"
    with pytest.raises(ValueError, match="unknown link backend"):
        with two_hosts(backend="dummynet"):
            pass


def test_namespaces_left_by_a_dead_run_are_removed():
    from teleop.netem.netns import cleanup_stale, create_ns

    dead = subprocess.Popen(["true"])
    dead.wait()
    name = f"otl-{dead.pid}-deadbeef-a"
    create_ns(name)
    try:
        assert name in cleanup_stale()
        assert name not in list_ns()
    finally:
        subprocess.run(["ip", "netns", "del", name], capture_output=True)
