"""The impairment model itself (no namespaces needed): facts about drop/release decisions."""

from __future__ import annotations

import math

import pytest

from teleop.netem import Impairment, Scheduler


def test_delay_and_jitter_stay_inside_the_configured_window():
    sched = Scheduler(Impairment(delay_ms=20, jitter_ms=5, keep_order=False, seed=3))
    delays = [(sched.release_time(100.0, 64, 0) - 100.0) * 1000 for _ in range(5000)]
    assert min(delays) >= 15.0 and max(delays) <= 25.0
    assert abs(sum(delays) / len(delays) - 20.0) < 0.2  # uniform +-5: std of the mean ~0.04 ms
    assert abs(math.sqrt(sum((d - 20) ** 2 for d in delays) / len(delays)) - 5 / math.sqrt(3)) < 0.15


def test_loss_is_binomial_and_reproducible_with_the_seed():
    n, p = 20000, 0.05
    runs = []
    for _ in range(2):
        sched = Scheduler(Impairment(loss=p, seed=11))
        runs.append([sched.release_time(0.0, 64, 0) is None for _ in range(n)])
    assert runs[0] == runs[1]
    lost = sum(runs[0])
    assert abs(lost - n * p) < 4 * math.sqrt(n * p * (1 - p))
    assert sched.drops["loss"] == lost


def test_keep_order_never_lets_a_packet_overtake():
    sched = Scheduler(Impairment(delay_ms=10, jitter_ms=9, seed=1))
    releases = [sched.release_time(i * 0.001, 64, 0) for i in range(2000)]
    assert releases == sorted(releases)


def test_reorder_sends_some_packets_without_delay():
    sched = Scheduler(Impairment(delay_ms=10, reorder=0.25, seed=2))
    releases = [sched.release_time(i * 0.001, 64, 0) - i * 0.001 for i in range(4000)]
    immediate = sum(1 for r in releases if r == 0.0)
    assert abs(immediate - 1000) < 4 * math.sqrt(4000 * 0.25 * 0.75)
    assert all(r == 0.0 or r >= 0.010 - 1e-9 for r in releases)


def test_rate_limit_serialises_back_to_back_packets():
    sched = Scheduler(Impairment(rate_kbit=1000))  # 1250 bytes -> 10 ms on the wire
    releases = [sched.release_time(0.0, 1250, 0) for _ in range(5)]
    assert releases == pytest.approx([0.01, 0.02, 0.03, 0.04, 0.05])


def test_cut_and_queue_limit_drop_and_count():
    sched = Scheduler(Impairment(cut=True))
    assert all(sched.release_time(0.0, 64, 0) is None for _ in range(10))
    assert sched.drops["cut"] == 10
    sched.update(Impairment(limit=5))
    assert sched.release_time(0.0, 64, queued=5) is None and sched.drops["queue"] == 1
    assert sched.release_time(0.0, 64, queued=4) == 0.0


@pytest.mark.parametrize("bad", [dict(loss=1.5), dict(delay_ms=-1), dict(reorder=-0.1), dict(limit=0),
                                 dict(rate_kbit=-5)])
def test_invalid_impairments_are_rejected(bad):
    with pytest.raises(ValueError):
        Impairment(**bad)


def test_round_trip_through_dict_and_unknown_fields_rejected():
    imp = Impairment(delay_ms=5, loss=0.1, seed=4)
    assert Impairment.from_dict(imp.to_dict()) == imp
    with pytest.raises(ValueError, match="unknown impairment fields"):
        Impairment.from_dict({"delay": 5})


def test_netem_arguments_mirror_the_model():
    from teleop.netem.links import netem_args

    args = netem_args(Impairment(delay_ms=20, jitter_ms=5, loss=0.01, reorder=0.1, rate_kbit=500, limit=50))
    assert args == ["limit", "50", "delay", "20ms", "5ms", "loss", "1.000000%", "reorder", "10.000000%",
                    "rate", "500kbit"]
    assert "100.000000%" in netem_args(Impairment(cut=True))
