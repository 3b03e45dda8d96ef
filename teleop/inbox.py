"""Latest-value inbox: the control loop's non-blocking view of one incoming stream.

``push`` (called from the transport's receive thread, or directly by an in-process runner) decodes,
validates and keeps only the newest message in sequence order; it is cheap and never raises.
``take`` (control loop) returns the newest message not yet taken, or None. Counters explain every
message that was not delivered (DESIGN.md section 6: malformed / non-finite / replayed -> rejected,
counted, treated as missing).
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from typing import Any, NamedTuple

from schemas import DecodeError, decoder

_monotonic_ns = time.monotonic_ns
_tuple_new = tuple.__new__


class Received(NamedTuple):
    msg: Any  # a decoded, validated schemas message
    t_recv_ns: int  # our monotonic clock at reception [ns]


@dataclass
class InboxStats:
    received: int = 0  # payloads that arrived
    accepted: int = 0  # valid, in-order messages stored
    decode_errors: int = 0  # malformed, wrong type, non-finite, oversize
    duplicates: int = 0  # same seq as the newest accepted
    out_of_order: int = 0  # seq older than the newest accepted (late or replayed)
    stale: int = 0  # newest message too old when the loop looked (discarded)
    overwritten: int = 0  # accepted but replaced by a newer one before ``take``
    resyncs: int = 0  # sender restarted (seq went back for ``resync_after`` messages in a row)
    internal_errors: int = 0  # anything else in the callback (should stay 0)


class _PySlot:
    """The sequence-ordered one-slot handoff in Python, behind a lock: the reference implementation of
    ``teleop._slot.Slot`` (which is the same state machine in one GIL-atomic C call per method, so the
    200 Hz receive path takes no lock), and the fallback where the extension is not built.

    ``offer(item, seq)`` returns a verdict: < 0 rejected (DUPLICATE, OUT_OF_ORDER), > 0 stored, with bit
    OVERWROTE when the previous item was never taken and RESYNCED when the sender restarted."""

    def __init__(self, resync_after: int = 50) -> None:
        if resync_after < 1:
            raise ValueError("resync_after must be >= 1")
        self._resync_after = resync_after
        self._lock = threading.Lock()
        self._latest: Any = None
        self._fresh = False
        self.last_seq = -1
        self._backwards = 0

    def offer(self, item: Any, seq: int) -> int:
        with self._lock:
            verdict = STORED
            if seq <= self.last_seq:
                if seq == self.last_seq:
                    return DUPLICATE
                self._backwards += 1
                if self._backwards < self._resync_after:
                    return OUT_OF_ORDER
                verdict |= RESYNCED
            self._backwards = 0
            if self._fresh:
                verdict |= OVERWROTE
            self.last_seq = seq
            self._latest = item
            self._fresh = True
            return verdict

    def take(self) -> Any:
        with self._lock:
            if not self._fresh:
                return None
            self._fresh = False
            return self._latest

    def peek(self) -> Any:
        return self._latest

    def reset(self) -> None:
        with self._lock:
            self._latest, self._fresh, self.last_seq, self._backwards = None, False, -1, 0


STORED, OVERWROTE, RESYNCED, DUPLICATE, OUT_OF_ORDER = 1, 2, 4, -1, -2
NO_C_SLOT_ENV = "OMNITELEOP_NO_C_SLOT"  # "1": use the Python slot (diagnostics, tests)
try:
    if os.environ.get(NO_C_SLOT_ENV, "") not in ("", "0"):
        raise ImportError(NO_C_SLOT_ENV)
    from teleop._slot import Slot as _Slot
except ImportError:  # not built (no C compiler at install time)
    _Slot = _PySlot
SLOT = "c" if _Slot is not _PySlot else "python"  # which handoff the inboxes use


class Inbox:
    """One-slot inbox for messages of class ``expect`` (thread-safe: producers and one consumer)."""

    def __init__(self, expect: type, *, max_bytes: int | None = None, resync_after: int = 50,
                 slot: type | None = None) -> None:
        self.expect = expect
        self.stats = InboxStats()
        self.last_error = ""  # text of the most recent decode error (for logs/diagnostics)
        self._decode = decoder(expect, max_bytes=max_bytes)
        self._slot = (slot or _Slot)(resync_after=resync_after)

    def on_sample(self, sample: Any) -> Received | None:
        """Zenoh subscriber callback; returns what was stored (None: rejected, see the counters)."""
        t = _monotonic_ns()
        try:
            data = sample.payload.to_bytes()
        except Exception:  # noqa: BLE001 - the callback must never raise
            self.stats.received += 1
            self.stats.internal_errors += 1
            return None
        return self.push_received(data, t)

    def push(self, data: bytes, t_recv_ns: int) -> bool:
        """Offer raw bytes received at ``t_recv_ns``; True if stored as the newest message."""
        return self.push_received(data, t_recv_ns) is not None

    def push_received(self, data: bytes, t_recv_ns: int) -> Received | None:
        """:meth:`push` returning the stored item (None if rejected), for callers that answer right away."""
        st = self.stats
        try:
            st.received += 1
            try:
                msg = self._decode(data)
            except DecodeError as exc:
                st.decode_errors += 1
                self.last_error = str(exc)
                return None
            item = _tuple_new(Received, (msg, t_recv_ns))  # Received(msg, t) minus its Python __new__
            verdict = self._slot.offer(item, msg.stamp.seq)
            if verdict > 0:
                st.accepted += 1
                if verdict & OVERWROTE:
                    st.overwritten += 1
                if verdict & RESYNCED:
                    st.resyncs += 1
                return item
            if verdict == DUPLICATE:
                st.duplicates += 1
            else:
                st.out_of_order += 1
            return None
        except Exception:  # noqa: BLE001 - never raise into the transport thread
            st.internal_errors += 1
            return None

    def take(self, now_ns: int | None = None, max_age_ns: int | None = None) -> Received | None:
        """Newest message not taken yet, or None. With ``max_age_ns``, an older one is discarded as stale."""
        item = self._slot.take()
        if max_age_ns is not None and item is not None:
            now = _monotonic_ns() if now_ns is None else now_ns
            if now - item.t_recv_ns > max_age_ns:
                self.stats.stale += 1
                return None
        return item

    def peek(self) -> Received | None:
        """Newest accepted message (taken or not), without consuming it."""
        return self._slot.peek()

    def reset(self) -> None:
        """Forget sequence state (e.g. when the peer's liveliness token reappears)."""
        self._slot.reset()
