"""Latest-value inbox: newest valid message only, every rejection counted, the callback never raises.

Every behaviour test runs on both handoffs: the compiled ``teleop._slot.Slot`` and the Python reference.
"""

import math
import threading

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas import FeedbackWrench, Stamp, TwistCommand, encode
from teleop import inbox as inbox_mod

try:
    from teleop._slot import Slot as CSlot
except ImportError:  # not built: only the Python slot is tested
    CSlot = None
SLOTS = [pytest.param(CSlot, id="c", marks=pytest.mark.skipif(CSlot is None, reason="teleop._slot not built")),
         pytest.param(inbox_mod._PySlot, id="python")]


_SLOT = [inbox_mod._Slot]


@pytest.fixture(params=SLOTS)
def slot(request):
    _SLOT[0] = request.param
    yield request.param
    _SLOT[0] = inbox_mod._Slot


def Inbox(expect, **kw):  # noqa: N802 - the class under test, built with this run's slot implementation
    return inbox_mod.Inbox(expect, slot=_SLOT[0], **kw)


def cmd(seq, **kw):
    return encode(TwistCommand(stamp=Stamp(seq=seq, t_send_ns=seq * 1000), **kw))


def test_take_returns_the_newest_once(slot):
    box = Inbox(TwistCommand)
    assert box.take() is None
    for seq in range(5):
        assert box.push(cmd(seq), 100 + seq)
    item = box.take()
    assert item.msg.seq == 4 and item.t_recv_ns == 104
    assert box.take() is None  # not new any more
    assert box.peek().msg.seq == 4
    assert box.stats.accepted == 5 and box.stats.overwritten == 4


def test_duplicates_and_out_of_order_are_rejected_and_counted(slot):
    box = Inbox(TwistCommand)
    box.push(cmd(10), 0)
    assert not box.push(cmd(10), 1)
    assert not box.push(cmd(3), 2)
    assert box.take().msg.seq == 10
    assert (box.stats.duplicates, box.stats.out_of_order) == (1, 1)


def test_malformed_wrong_type_and_non_finite_are_decode_errors(slot):
    box = Inbox(TwistCommand)
    env = msgpack.unpackb(cmd(1))
    env["body"]["xi_world"][2] = math.nan
    for junk in (b"", b"\xff" * 10, encode(FeedbackWrench()), msgpack.packb(env), cmd(2)[:-1]):
        assert not box.push(junk, 0)
    assert box.stats.decode_errors == 5 and box.stats.accepted == 0
    assert box.take() is None
    assert box.last_error


def test_stale_message_is_discarded_by_take(slot):
    box = Inbox(TwistCommand)
    box.push(cmd(1), t_recv_ns=0)
    assert box.take(now_ns=200_000_000, max_age_ns=100_000_000) is None
    assert box.stats.stale == 1
    box.push(cmd(2), t_recv_ns=150_000_000)
    assert box.take(now_ns=200_000_000, max_age_ns=100_000_000).msg.seq == 2


def test_sender_restart_resyncs_after_a_run_of_backwards_seqs(slot):
    box = Inbox(TwistCommand, resync_after=5)
    box.push(cmd(1000), 0)
    accepted = [box.push(cmd(k), k) for k in range(10)]
    assert accepted[:4] == [False] * 4 and accepted[4] and all(accepted[4:])
    assert box.stats.resyncs == 1 and box.take().msg.seq == 9


def test_reset_forgets_sequence_state(slot):
    box = Inbox(TwistCommand)
    box.push(cmd(50), 0)
    box.reset()
    assert box.take() is None
    assert box.push(cmd(0), 1)


def test_callback_never_raises_on_odd_samples(slot):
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


def test_the_compiled_slot_is_in_use_where_built():
    if CSlot is None:
        pytest.skip("teleop._slot not built (no C compiler)")
    assert inbox_mod.SLOT == "c" and inbox_mod._Slot is CSlot


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 6), st.lists(st.one_of(st.integers(-1, 40).map(lambda s: ("offer", s)),
                                             st.just(("take", None)), st.just(("reset", None))), max_size=80))
def test_c_and_python_slots_are_the_same_state_machine(resync_after, ops):
    if CSlot is None:
        pytest.skip("teleop._slot not built (no C compiler)")
    a, b = CSlot(resync_after=resync_after), inbox_mod._PySlot(resync_after=resync_after)
    for i, (op, seq) in enumerate(ops):
        if op == "offer":
            assert a.offer(("item", i), seq) == b.offer(("item", i), seq)
        elif op == "take":
            assert a.take() == b.take()
        else:
            a.reset(), b.reset()
        assert a.peek() == b.peek() and a.last_seq == b.last_seq


def test_slot_rejects_bad_arguments(slot):
    with pytest.raises(ValueError):
        slot(resync_after=0)
    s = slot()
    with pytest.raises(TypeError):
        s.offer("item", "seq")
    assert s.peek() is None and s.take() is None


def test_concurrent_producers_deliver_every_stored_item_exactly_once(slot):
    """Four threads race offering unique seqs while a consumer takes: every stored item is either taken once
    or counted as overwritten; nothing is delivered twice, out of order or lost without a count."""
    s = slot(resync_after=10**9)
    n, verdicts, taken = 20_000, [[] for _ in range(4)], []
    done = threading.Event()
    counter = iter(range(10**9))  # next() on a shared iterator is atomic: unique seqs, offered in any order

    def produce(k):
        for _ in range(n):
            seq = next(counter)
            verdicts[k].append((seq, s.offer(seq, seq)))

    def consume():
        while not done.is_set():
            item = s.take()
            if item is not None:
                taken.append(item)
        item = s.take()
        if item is not None:
            taken.append(item)

    threads = [threading.Thread(target=produce, args=(k,)) for k in range(4)]
    consumer = threading.Thread(target=consume)
    consumer.start()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    done.set()
    consumer.join()
    stored = [seq for v in verdicts for seq, verdict in v if verdict > 0]
    overwritten = sum(1 for v in verdicts for _, verdict in v if verdict > 0 and verdict & inbox_mod.OVERWROTE)
    rejected = [verdict for v in verdicts for _, verdict in v if verdict < 0]
    assert len(stored) + len(rejected) == 4 * n and len(stored) > n
    assert set(rejected) <= {inbox_mod.OUT_OF_ORDER}  # seqs are unique: a loser of a race is "late"
    assert len(set(taken)) == len(taken)  # nothing delivered twice
    assert taken == sorted(taken)  # in order
    assert len(taken) + overwritten == len(stored)  # every stored item taken once or counted overwritten


def test_slot_releases_what_it_no_longer_holds(slot):
    import sys

    s, first, second = slot(), object(), object()
    base = sys.getrefcount(first), sys.getrefcount(second)
    s.offer(first, 1)
    assert sys.getrefcount(first) == base[0] + 1
    s.offer(second, 2)  # replaces first
    assert sys.getrefcount(first) == base[0] and sys.getrefcount(second) == base[1] + 1
    assert s.take() is second and s.take() is None
    s.reset()
    assert sys.getrefcount(second) == base[1]
