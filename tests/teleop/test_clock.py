"""WallClock keeps absolute deadlines and counts overruns; SteppedClock is deterministic."""

from __future__ import annotations

import random
import time

import pytest

from teleop.clock import Clock, ClockStats, SteppedClock, WallClock


def test_both_clocks_satisfy_the_protocol():
    assert isinstance(WallClock(0.005), Clock)
    assert isinstance(SteppedClock(0.005), Clock)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan")])
def test_period_must_be_positive(bad):
    with pytest.raises(ValueError):
        WallClock(bad)
    with pytest.raises(ValueError):
        SteppedClock(bad)


def test_stepped_clock_time_moves_only_on_wait_and_advance():
    c = SteppedClock(1 / 200, start_s=2.0)
    assert c.now_ns() == 2_000_000_000
    c.wait()  # the first wait starts cycle 0 at start_s, like WallClock
    assert c.now_ns() == 2_000_000_000
    time.sleep(0.002)
    assert c.now() == 2.0
    for _ in range(200):
        c.wait()
    assert c.now_ns() == 3_000_000_000  # exact integer ns: no float drift
    c.advance(3)
    assert c.now_ns() == 3_015_000_000
    assert c.stats().cycles == 200
    assert c.stats().overruns == 0
    with pytest.raises(ValueError):
        c.advance(-1)


def test_stepped_clock_is_deterministic():
    def run() -> list[int]:
        c = SteppedClock(0.001)
        out = []
        for i in range(500):
            c.wait()
            if i % 7 == 0:
                c.advance(2)
            out.append(c.now_ns())
        return out

    assert run() == run()


def test_wall_clock_keeps_absolute_deadlines_despite_work_jitter():
    period = 0.010
    n = 40
    clock = WallClock(period)
    rng = random.Random(1)
    clock.wait()
    for _ in range(n):
        time.sleep(rng.uniform(0.0, 0.006))  # jittery work, below the period
        clock.wait()
    elapsed = (time.monotonic_ns() - clock.t0_ns) * 1e-9
    st = clock.stats()
    expected = (n + st.missed_deadlines) * period  # a noisy machine may overrun; then whole periods skip
    # A drifting sleep(period) loop would take ~n * (period + 3 ms) = +120 ms; absolute deadlines do not.
    assert expected <= elapsed <= expected + 0.060
    assert st.cycles == n
    # every cycle starts on the grid t0 + k * period
    assert (clock.deadline_ns - clock.t0_ns) % clock.period_ns == 0
    assert (clock.deadline_ns - clock.t0_ns) // clock.period_ns == n + st.missed_deadlines


def test_wall_clock_counts_an_overrun_and_skips_ahead_without_bursting():
    clock = WallClock(0.010)
    clock.wait()
    clock.wait()
    before = clock.stats()
    time.sleep(0.035)  # injected overrun: 3.5 periods of work
    t_call = time.monotonic_ns()
    skipped = clock.wait()
    st = clock.stats()
    assert skipped >= 3
    assert st.overruns == before.overruns + 1
    assert st.missed_deadlines >= before.missed_deadlines + 3
    # skipped ahead to a grid deadline in the future of the call, rather than returning at once
    assert clock.deadline_ns > t_call
    assert (clock.deadline_ns - clock.t0_ns) % clock.period_ns == 0
    assert st.work_max_all_s >= 0.035


def test_wall_clock_stats_are_ordered_and_cover_the_work():
    clock = WallClock(0.005, window=16)
    clock.wait()
    for _ in range(20):
        time.sleep(0.001)
        clock.wait()
    st = clock.stats()
    assert isinstance(st, ClockStats)
    assert st.window == 16
    assert 0.001 <= st.work_p50_s <= st.work_p99_s <= st.work_max_s <= st.work_max_all_s
    assert st.late_p99_s >= 0.0
    assert set(st.as_dict()) >= {"work_p50_s", "work_p99_s", "work_max_s", "overruns"}


def test_wall_clock_reset_reanchors_the_schedule():
    clock = WallClock(0.005)
    clock.wait()
    time.sleep(0.03)
    clock.reset()
    assert clock.wait() == 0  # re-anchored: the pause is not an overrun
    assert clock.stats().overruns == 0
