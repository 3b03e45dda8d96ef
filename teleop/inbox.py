"""Latest-value inbox: the control loop's non-blocking view of one incoming stream.

``push`` (called from the transport's receive thread, or directly by an in-process runner) decodes,
validates and keeps only the newest message in sequence order; it is cheap and never raises.
``take`` (control loop) returns the newest message not yet taken, or None. Counters explain every
message that was not delivered (DESIGN.md section 6: malformed / non-finite / replayed -> rejected,
counted, treated as missing).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any, NamedTuple

from schemas import DecodeError, decode

_monotonic_ns = time.monotonic_ns
_tuple_new = tuple.__new__


class Received(NamedTuple):
    msg: Any  # a decoded, validated schemas message
    t_recv_ns: int  # our monotonic clock at reception [ns]


def _received(msg: Any, t_recv_ns: int) -> Received:
    return _tuple_new(Received, (msg, t_recv_ns))  # what Received(msg, t) does, minus its Python __new__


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


class Inbox:
    """One-slot inbox for messages of class ``expect`` (thread-safe; one producer, one consumer)."""

    def __init__(self, expect: type, *, max_bytes: int | None = None, resync_after: int = 50) -> None:
        self.expect = expect
        self.stats = InboxStats()
        self.last_error = ""  # text of the most recent decode error (for logs/diagnostics)
        self._max_bytes = max_bytes
        self._resync_after = resync_after
        self._lock = threading.Lock()
        self._latest: Received | None = None
        self._fresh = False
        self._last_seq = -1
        self._backwards = 0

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
                msg = decode(data, max_bytes=self._max_bytes, expect=self.expect)
            except DecodeError as exc:
                st.decode_errors += 1
                self.last_error = str(exc)
                return None
            seq = msg.stamp.seq
            item = _received(msg, t_recv_ns)
            with self._lock:
                if seq <= self._last_seq:
                    if seq == self._last_seq:
                        st.duplicates += 1
                        return None
                    self._backwards += 1
                    if self._backwards < self._resync_after:
                        st.out_of_order += 1
                        return None
                    st.resyncs += 1
                self._backwards = 0
                if self._fresh:
                    st.overwritten += 1
                self._last_seq = seq
                self._latest = item
                self._fresh = True
                st.accepted += 1
                return item
        except Exception:  # noqa: BLE001 - never raise into the transport thread
            st.internal_errors += 1
            return None

    def take(self, now_ns: int | None = None, max_age_ns: int | None = None) -> Received | None:
        """Newest message not taken yet, or None. With ``max_age_ns``, an older one is discarded as stale."""
        with self._lock:
            if not self._fresh:
                return None
            self._fresh = False
            item = self._latest
        if max_age_ns is not None and item is not None:
            now = _monotonic_ns() if now_ns is None else now_ns
            if now - item.t_recv_ns > max_age_ns:
                self.stats.stale += 1
                return None
        return item

    def peek(self) -> Received | None:
        """Newest accepted message (taken or not), without consuming it."""
        return self._latest

    def reset(self) -> None:
        """Forget sequence state (e.g. when the peer's liveliness token reappears)."""
        with self._lock:
            self._latest, self._fresh, self._last_seq, self._backwards = None, False, -1, 0
