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
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

from schemas import DecodeError, decoder
from schemas.codec import fast_decoder, python_decoder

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


class _PyReceiver:
    """The inbox's receive path in Python: the reference implementation of ``teleop._inbox.Receiver``
    (the same steps in C, one GIL-atomic call per sample, no lock) and the fallback where the extension
    is not built. Calling it with a zenoh sample (or ``push(data, t_recv_ns)``) decodes, then stores the
    message if its seq is newer than the newest stored one, counting every message that is not stored."""

    def __init__(self, decode: Any, fast: Any, limit: int, expect: type, decode_error: type, received: type,
                 resync_after: int = 50) -> None:
        if resync_after < 1:
            raise ValueError("resync_after must be >= 1")
        self._decode, self._fast, self._limit, self._expect = decode, fast, limit, expect
        self._decode_error, self._received_cls = decode_error, received
        self._resync_after = resync_after
        self._lock = threading.Lock()
        self._latest: Any = None
        self._fresh = False
        self.last_seq = -1
        self._backwards = 0
        self.last_error = ""
        self.received = self.accepted = self.decode_errors = self.duplicates = self.out_of_order = 0
        self.stale = self.overwritten = self.resyncs = self.internal_errors = 0

    def __call__(self, sample: Any) -> Any:
        t = _monotonic_ns()
        try:
            data = sample.payload.to_bytes()
        except Exception:  # noqa: BLE001 - the callback must never raise
            self.received += 1
            self.internal_errors += 1
            return None
        return self.push(data, t)

    def push(self, data: bytes, t_recv_ns: int) -> Any:
        self.received += 1
        msg = None
        if self._fast is not None:
            try:
                msg = self._fast(data, self._limit)
            except Exception:  # noqa: BLE001 - MemoryError or a decline: the full decoder decides
                msg = None
        try:
            if type(msg) is not self._expect:
                msg = self._decode(data)
        except self._decode_error as exc:
            self.decode_errors += 1
            try:
                self.last_error = str(exc)
            except Exception:  # noqa: BLE001 - keep the previous text (as the C receiver does)
                pass
            return None
        except Exception:  # noqa: BLE001 - never raise into the transport thread
            self.internal_errors += 1
            return None
        try:
            seq = msg.stamp.seq
            item = _tuple_new(self._received_cls, (msg, t_recv_ns))
        except Exception:  # noqa: BLE001
            self.internal_errors += 1
            return None
        with self._lock:
            if seq <= self.last_seq:
                if seq == self.last_seq:
                    self.duplicates += 1
                    return None
                self._backwards += 1
                if self._backwards < self._resync_after:
                    self.out_of_order += 1
                    return None
                self.resyncs += 1
            self._backwards = 0
            if self._fresh:
                self.overwritten += 1
            self.last_seq = seq
            self._latest = item
            self._fresh = True
            self.accepted += 1
            return item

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


NO_C_INBOX_ENV = "OMNITELEOP_NO_C_INBOX"  # "1": use the Python receiver (diagnostics, tests)
try:
    if os.environ.get(NO_C_INBOX_ENV, "") not in ("", "0"):
        raise ImportError(NO_C_INBOX_ENV)
    from teleop._inbox import Receiver as _Receiver
except ImportError:  # not built (no C compiler at install time)
    _Receiver = _PyReceiver
RECEIVER = "c" if _Receiver is not _PyReceiver else "python"  # which receive path the inboxes use
_STAT_FIELDS = tuple(f.name for f in fields(InboxStats))


class Inbox:
    """One-slot inbox for messages of class ``expect`` (thread-safe: producers and one consumer).

    ``on_sample`` is the receiver object itself (zenoh calls it directly: with the C receiver no Python
    frame runs per sample). ``stats`` is a snapshot of the counters."""

    def __init__(self, expect: type, *, max_bytes: int | None = None, resync_after: int = 50,
                 receiver: type | None = None) -> None:
        self.expect = expect
        fast = fast_decoder(expect)  # tried first; what it declines goes to the full Python decoder
        full = python_decoder(expect, max_bytes=max_bytes) if fast is not None else decoder(expect, max_bytes=max_bytes)
        self._rx = (receiver or _Receiver)(full, fast, max_bytes or 0, expect, DecodeError, Received, resync_after)
        self.on_sample = self._rx  # zenoh subscriber callback: sample -> stored item, or None if rejected
        self.push_received = self._rx.push  # (data, t_recv_ns) -> stored item, or None if rejected

    @property
    def stats(self) -> InboxStats:
        """The counters now (a snapshot)."""
        rx = self._rx
        return InboxStats(*(getattr(rx, name) for name in _STAT_FIELDS))

    @property
    def last_error(self) -> str:
        """Text of the most recent decode error (for logs/diagnostics)."""
        return self._rx.last_error

    def count_internal_error(self) -> None:
        """Count a sample that failed before reaching the inbox (received, and an internal error)."""
        self._rx.received += 1
        self._rx.internal_errors += 1

    def push(self, data: bytes, t_recv_ns: int) -> bool:
        """Offer raw bytes received at ``t_recv_ns``; True if stored as the newest message."""
        return self._rx.push(data, t_recv_ns) is not None

    def take(self, now_ns: int | None = None, max_age_ns: int | None = None) -> Received | None:
        """Newest message not taken yet, or None. With ``max_age_ns``, an older one is discarded as stale."""
        item = self._rx.take()
        if max_age_ns is not None and item is not None:
            now = _monotonic_ns() if now_ns is None else now_ns
            if now - item.t_recv_ns > max_age_ns:
                self._rx.stale += 1
                return None
        return item

    def peek(self) -> Received | None:
        """Newest accepted message (taken or not), without consuming it."""
        return self._rx.peek()

    def reset(self) -> None:
        """Forget sequence state (e.g. when the peer's liveliness token reappears)."""
        self._rx.reset()
