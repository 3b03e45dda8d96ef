"""The emulated link between two (or three) namespaces measured from the outside with UDP probes.

Tolerances: the userspace forwarder and the probe are Python processes on a shared 2-core machine; on
an idle machine they add ~1-2 ms to a round trip (measured: 20+-5 ms each way -> median RTT ~41.2 ms).
Medians are checked to -2/+8 ms of the request (scheduling only adds latency; see conftest), minima
against the hard floor (no packet can arrive before its configured delay), spreads by quartiles, loss
counts against 4-sigma binomial bounds. Medians and quartiles rather than means and standard deviations:
a process stalled by CPU starvation delays a run of consecutive probes, which drags a mean or stdev but
moves an order statistic by only a few ranks. Probe runs last well over twice a long (200 ms) stall plus
the round trip (packets in flight when it starts are held too).
"""

from __future__ import annotations

import math
import statistics
import subprocess

import pytest
from conftest import assert_median_rtt, start_echo, udp_ping

from teleop.netem import Impairment, NetnsError, three_hosts, two_hosts
from teleop.netem.impairment import Scheduler
from teleop.netem.netns import list_ns, pids_in

pytestmark = [pytest.mark.integration, pytest.mark.usefixtures("netns_ok")]


def _inversions(order: list[int]) -> int:
    return sum(1 for x, y in zip(order, order[1:], strict=False) if y < x)


def _iqr(values: list[float]) -> float:
    q1, _, q3 = statistics.quantiles(values, n=4, method="inclusive")
    return q3 - q1


def _model_rtt_ms(delay_ms: float, jitter_ms: float, interval: float, count: int, seed: int) -> list[float]:
    """RTTs the impairment model gives `count` probes sent every `interval` s over an ideal host (no
    processing time): one `Scheduler` per direction, seeded as the forwarder seeds them."""
    ab = Scheduler(Impairment(delay_ms=delay_ms, jitter_ms=jitter_ms, seed=seed))
    ba = Scheduler(Impairment(delay_ms=delay_ms, jitter_ms=jitter_ms, seed=seed + 1))
    rtt = []
    for i in range(count):
        at_b = ab.release_time(i * interval, 92, 0)  # 92 B: the probe packet (matters only with a rate)
        rtt.append((ba.release_time(at_b, 92, 0) - i * interval) * 1000.0)
    return rtt


def test_delay_with_jitter_matches_the_request():
    with two_hosts(delay_ms=20, jitter_ms=5, seed=7) as net:
        start_echo(net)
        # 400 probes (4 s), so that a stall of a few hundred ms catches under a tenth of them
        r = udp_ping(net, net.b.addr, count=400, interval=0.01)
    rtt = r["rtt_ms"]
    assert r["received"] == 400
    assert_median_rtt(rtt, 40.0)
    assert min(rtt) >= 30.0 - 0.5  # 2 x (20 - 5) ms: nothing beats the configured minimum
    # Spread: the model draws each one-way delay uniformly in 20 +- 5 ms, so the RTT spread is the sum
    # of two uniforms, a triangle on +-10 ms with IQR 2 x (10 - sqrt(50)) = 5.86 ms; keeping FIFO order
    # trims it a little (the model over 20000 probes at this interval: 5.69 ms). A 400-probe sample's
    # IQR lies within 0.84-1.18x of that for 99.8% of seeds; measured here 1.01-1.05x (idle, 8 runs),
    # <= 1.14x with the forwarder stopped for 200 ms and <= 1.19x for 300 ms (stalled probes go to the
    # tail and shift the quartiles by a few ranks), 1.02-1.23x next to two busy loops. Band 0.75-1.35x:
    # the sampling spread plus that scheduling noise; it fails without jitter (measured 0.06x) and with
    # twice the jitter (measured 1.77x; FIFO order keeps that below 2x).
    model_iqr = _iqr(_model_rtt_ms(20.0, 5.0, 0.01, 20000, seed=1000))
    assert 0.75 * model_iqr < _iqr(rtt) < 1.35 * model_iqr, (_iqr(rtt), model_iqr)


def test_loss_is_within_binomial_bounds_and_counted():
    n, p = 1000, 0.10
    with two_hosts(seed=5) as net:
        net.set(loss=p, direction="ab")
        start_echo(net)
        # losses expected, so the probe waits out `wait`: 1 s (5x a long stall) instead of the default 2 s
        # still lets every echo the link delivered be counted, which the last check relies on
        r = udp_ping(net, net.b.addr, count=n, interval=0.002, wait=1.0)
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
        restored = udp_ping(net, net.b.addr, count=60)  # 0.6 s: a 200 ms stall catches < half of them
    assert cut["received"] == 0
    assert restored["received"] == 60
    assert_median_rtt(restored["rtt_ms"], 10.0)  # the pre-cut delay is back


def test_impairment_changes_at_run_time():
    with two_hosts(delay_ms=5) as net:
        start_echo(net)
        # enough probes that a 200 ms stall catches under half of them (those sent during it and the
        # RTT before it): 0.6 s at 10 ms RTT, 1 s at 100 ms
        before = udp_ping(net, net.b.addr, count=60)
        net.set(delay_ms=50)
        after = udp_ping(net, net.b.addr, count=100)
    assert_median_rtt(before["rtt_ms"], 10.0)
    assert_median_rtt(after["rtt_ms"], 100.0)
    assert min(after["rtt_ms"]) >= 100.0 - 0.5


def test_rate_limit_spreads_a_burst():
    # 40 datagrams of 1250 B payload (1278 B IP packets) at 1 Mbit/s take >= 40 x 10.2 ms on the wire
    with two_hosts(rate_kbit=1000) as net:
        start_echo(net)
        r = udp_ping(net, net.b.addr, count=40, interval=0.0, size=1250)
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
        to_r = udp_ping(net, net.r.addrs[0], count=60)  # 0.6 s: a 200 ms stall catches < half of them
        to_b = udp_ping(net, net.b.addr, count=60)
        net.cut(link="rb")
        cut_b = udp_ping(net, net.b.addr, count=20, wait=0.3)
        still_r = udp_ping(net, net.r.addrs[0], count=20)
    assert net.b.addr == "10.231.2.1" and net.r.addrs == ["10.231.1.2", "10.231.2.2"]
    assert_median_rtt(to_r["rtt_ms"], 20.0)
    assert_median_rtt(to_b["rtt_ms"], 40.0)  # two links each way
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
