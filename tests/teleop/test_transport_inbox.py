"""Latest-value inbox: newest valid message only, every rejection counted, the callback never raises."""

import math

import msgpack

from schemas import FeedbackWrench, Stamp, TwistCommand, encode
from teleop.inbox import Inbox


def cmd(seq, **kw):
    return encode(TwistCommand(stamp=Stamp(seq=seq, t_send_ns=seq * 1000), **kw))


def test_take_returns_the_newest_once():
    box = Inbox(TwistCommand)
    assert box.take() is None
    for seq in range(5):
        assert box.push(cmd(seq), 100 + seq)
    item = box.take()
    assert item.msg.seq == 4 and item.t_recv_ns == 104
    assert box.take() is None  # not new any more
    assert box.peek().msg.seq == 4
    assert box.stats.accepted == 5 and box.stats.overwritten == 4


def test_duplicates_and_out_of_order_are_rejected_and_counted():
    box = Inbox(TwistCommand)
    box.push(cmd(10), 0)
    assert not box.push(cmd(10), 1)
    assert not box.push(cmd(3), 2)
    assert box.take().msg.seq == 10
    assert (box.stats.duplicates, box.stats.out_of_order) == (1, 1)


def test_malformed_wrong_type_and_non_finite_are_decode_errors():
    box = Inbox(TwistCommand)
    env = msgpack.unpackb(cmd(1))
    env["body"]["xi_world"][2] = math.nan
    for junk in (b"", b"\xff" * 10, encode(FeedbackWrench()), msgpack.packb(env), cmd(2)[:-1]):
        assert not box.push(junk, 0)
    assert box.stats.decode_errors == 5 and box.stats.accepted == 0
    assert box.take() is None
    assert box.last_error


def test_stale_message_is_discarded_by_take():
    box = Inbox(TwistCommand)
    box.push(cmd(1), t_recv_ns=0)
    assert box.take(now_ns=200_000_000, max_age_ns=100_000_000) is None
    assert box.stats.stale == 1
    box.push(cmd(2), t_recv_ns=150_000_000)
    assert box.take(now_ns=200_000_000, max_age_ns=100_000_000).msg.seq == 2


def test_sender_restart_resyncs_after_a_run_of_backwards_seqs():
    box = Inbox(TwistCommand, resync_after=5)
    box.push(cmd(1000), 0)
    accepted = [box.push(cmd(k), k) for k in range(10)]
    assert accepted[:4] == [False] * 4 and accepted[4] and all(accepted[4:])
    assert box.stats.resyncs == 1 and box.take().msg.seq == 9


def test_reset_forgets_sequence_state():
    box = Inbox(TwistCommand)
    box.push(cmd(50), 0)
    box.reset()
    assert box.take() is None
    assert box.push(cmd(0), 1)


def test_callback_never_raises_on_odd_samples():
    box = Inbox(TwistCommand)

    class NoPayload:
        pass

    class BadPayload:
        class payload:  # noqa: N801
            @staticmethod
            def to_bytes():
                raise RuntimeError("boom")

    box.on_sample(NoPayload())
    box.on_sample(BadPayload())
    assert box.stats.internal_errors == 2 and box.stats.received == 2
