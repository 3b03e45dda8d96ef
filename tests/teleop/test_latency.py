"""LatencyTracker against simulated, unsynchronised clocks (offset, drift, asymmetry, jitter, loss)."""

import math

import numpy as np
import pytest

from teleop.latency import LatencyTracker


class SimClock:
    """Local clock of one host: local = offset + (1 + drift) * true_time."""

    def __init__(self, offset_s: float, drift_ppm: float) -> None:
        self.offset_s, self.rate = offset_s, 1.0 + drift_ppm * 1e-6

    def ns(self, t_true: float) -> int:
        return int(round((self.offset_s + self.rate * t_true) * 1e9))


def simulate(*, offset_s, drift_ppm, up_s, down_s, jitter_s, loss, n=2000, period=0.005, hold_s=4e-4, seed=1):
    """A (tracker under test) sends at 200 Hz; B replies to each message it receives after ``hold_s``.

    Returns A's report, the true up/down delays of the delivered round trips and B's clock model.
    """
    rng = np.random.default_rng(seed)
    clock_a, clock_b = SimClock(0.0, 0.0), SimClock(offset_s, drift_ppm)
    a, b = LatencyTracker(), LatencyTracker()
    true_up, true_down, true_rtt = [], [], []
    for k in range(n):
        t = 10.0 + k * period
        st = a.stamp_outgoing(k, clock_a.ns(t))
        if rng.random() < loss:
            continue
        d_up = up_s + rng.exponential(jitter_s)
        b.on_incoming(st, clock_b.ns(t + d_up))
        t_reply = t + d_up + hold_s
        reply = b.stamp_outgoing(k, clock_b.ns(t_reply))
        if rng.random() < loss:
            continue
        d_down = down_s + rng.exponential(jitter_s)
        a.on_incoming(reply, clock_a.ns(t_reply + d_down))
        true_up.append(d_up)
        true_down.append(d_down)
        true_rtt.append(d_up + d_down)
    return a.report(), np.array(true_up), np.array(true_down), np.array(true_rtt)


@pytest.mark.parametrize("offset_s", [5.0, -5.0])
@pytest.mark.parametrize("drift_ppm", [100.0, -100.0])
def test_recovers_rtt_and_one_way_with_offset_drift_asymmetry_jitter_loss(offset_s, drift_ppm):
    rep, up, down, rtt = simulate(offset_s=offset_s, drift_ppm=drift_ppm, up_s=0.002, down_s=0.006,
                                  jitter_s=0.0003, loss=0.05)
    window = rep.samples
    up, down, rtt = up[-window:], down[-window:], rtt[-window:]
    assert abs(rep.rtt_p50 - np.median(rtt)) < 0.2e-3
    assert abs(rep.rtt_p99 - np.percentile(rtt, 99)) < 0.2e-3
    assert abs(rep.rtt_max - rtt.max()) < 0.2e-3
    # Round trips cannot reveal asymmetry: the honest bound is about half the minimum RTT, and the
    # one-way estimates (which then split the RTT evenly) are within it.
    assert rep.rtt_min / 2 <= rep.asymmetry_bound <= rep.rtt_p50 / 2 + 0.1e-3
    assert abs(rep.up_p50 - np.median(up)) <= rep.asymmetry_bound
    assert abs(rep.down_p50 - np.median(down)) <= rep.asymmetry_bound
    assert abs(rep.up_p99 - np.percentile(up, 99)) <= rep.asymmetry_bound + 0.2e-3
    # offset (peer clock minus ours, at the last sample) within the same bound; drift is tracked
    t_end = 10.0 + 2000 * 0.005
    true_offset = offset_s + drift_ppm * 1e-6 * t_end
    assert abs(rep.offset - true_offset) <= rep.asymmetry_bound + 0.1e-3
    assert abs(rep.drift_ppm - drift_ppm) < 20.0


def test_symmetric_link_gives_tight_one_way_estimates():
    rep, up, down, _ = simulate(offset_s=3.0, drift_ppm=50.0, up_s=0.004, down_s=0.004, jitter_s=0.0001,
                                loss=0.0)
    assert abs(rep.up_p50 - 0.004) < 0.3e-3
    assert abs(rep.down_p50 - 0.004) < 0.3e-3


def test_empty_and_first_messages():
    tr = LatencyTracker()
    rep = tr.report()
    assert rep.samples == 0 and math.isnan(rep.rtt_p50)
    st = tr.stamp_outgoing(0, 123)
    assert st.echo_seq == -1 and st.seq == 0 and st.t_send_ns == 123


def test_echo_fields_describe_the_last_received_message():
    a, b = LatencyTracker(), LatencyTracker()
    b.on_incoming(a.stamp_outgoing(7, 1_000), 50_000)
    st = b.stamp_outgoing(3, 80_000)
    assert (st.echo_seq, st.echo_t_send_ns, st.echo_t_recv_ns, st.echo_hold_ns) == (7, 1_000, 50_000, 30_000)
    assert a.on_incoming(st, 2_000_000) == pytest.approx((2_000_000 - 1_000 - 30_000) * 1e-9)


def test_impossible_echo_is_ignored():
    a = LatencyTracker()
    from schemas import Stamp

    bogus = Stamp(seq=1, t_send_ns=10, echo_seq=0, echo_t_send_ns=10**12, echo_t_recv_ns=5, echo_hold_ns=5)
    assert a.on_incoming(bogus, 100) is None
    assert a.report().samples == 0


def test_bad_parameters_raise():
    with pytest.raises(ValueError):
        LatencyTracker(window=2)
    with pytest.raises(ValueError):
        LatencyTracker(fit_fraction=0.0)
