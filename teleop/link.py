"""The station-facing link: named streams out, latest-value inboxes in, peer presence.

Stations talk to a :class:`Link` only, so the same station code runs over Zenoh between two hosts
(:class:`ZenohLink`) and in the in-process lockstep runner (:class:`LoopbackNetwork`, a simulated
network with delay, jitter, loss and cuts on the stepped clock). Streams and their QoS:

| stream    | message        | direction        | QoS (Zenoh)                                   |
|-----------|----------------|------------------|-----------------------------------------------|
| twist     | TwistCommand   | master -> aerial | REAL_TIME, express, DROP, best effort         |
| wrench    | FeedbackWrench | aerial -> master | REAL_TIME, express, DROP, best effort         |
| telemetry | Telemetry      | aerial -> any    | DATA_LOW, DROP                                |
| status    | Status         | both             | INTERACTIVE_LOW, reliable                     |
| events    | Event          | both             | INTERACTIVE_LOW, reliable                     |

The control streams (twist, wrench) carry latency stamps from the link's :class:`LatencyTracker`; the
station calls :meth:`Link.observe` with every control message it takes from an inbox.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Callable, Iterable
from typing import Any, Protocol

import numpy as np

from schemas import Event, FeedbackWrench, Stamp, Status, Telemetry, TwistCommand, encode
from teleop.inbox import Inbox
from teleop.latency import LatencyTracker

STREAMS: dict[str, type] = {
    "twist": TwistCommand,
    "wrench": FeedbackWrench,
    "telemetry": Telemetry,
    "status": Status,
    "events": Event,
}
CONTROL_STREAMS = ("twist", "wrench")

Tap = Callable[[str, str, bytes, int], None]  # (direction "tx"/"rx", stream, payload, t_ns)


class Link(Protocol):
    tracker: LatencyTracker

    def send(self, stream: str, msg: Any, now_ns: int) -> bool:
        """Stamp, encode and send; never raises (False: not sent, counted)."""
        ...

    def inbox(self, stream: str) -> Inbox:
        """The latest-value inbox of an inbound stream (declared at construction)."""
        ...

    def peer_alive(self) -> bool | None:
        """Peer station's liveliness (None: this link has no presence information)."""
        ...

    def observe(self, msg: Any, t_recv_ns: int) -> float | None:
        """Feed a taken control message's stamp to the latency tracker; returns the RTT sample [s]."""
        ...

    def close(self) -> None:
        ...


class _LinkBase:
    """Shared stamping, seq numbering and optional recording tap."""

    def __init__(self, inbound: Iterable[str], tap: Tap | None) -> None:
        self.tracker = LatencyTracker()
        self.tap = tap
        self._seq = dict.fromkeys(STREAMS, 0)
        self._inboxes = {s: Inbox(STREAMS[s]) for s in inbound}
        self.send_errors = 0
        self.sent = 0

    def _encode(self, stream: str, msg: Any, now_ns: int) -> bytes | None:
        seq = self._seq[stream]
        self._seq[stream] = seq + 1
        if stream in CONTROL_STREAMS:
            stamp = self.tracker.stamp_outgoing(seq, now_ns)
        else:
            stamp = Stamp(seq=seq, t_send_ns=now_ns)
        try:
            data = encode(msg, stamp)
        except Exception:  # noqa: BLE001 - a bad message is counted, never raised into the loop
            self.send_errors += 1
            return None
        if self.tap is not None:
            self.tap("tx", stream, data, now_ns)
        return data

    def inbox(self, stream: str) -> Inbox:
        return self._inboxes[stream]

    def observe(self, msg: Any, t_recv_ns: int) -> float | None:
        return self.tracker.on_incoming(msg.stamp, t_recv_ns)


class ZenohLink(_LinkBase):
    """Link over a :class:`teleop.transport.Transport` (one Zenoh session per station)."""

    def __init__(self, transport: Any, peer_role: str, inbound: Iterable[str], tap: Tap | None = None) -> None:
        from teleop.transport import QOS_CONTROL, QOS_EVENTS, QOS_TELEMETRY

        inbound = tuple(inbound)
        super().__init__(inbound, tap)
        self.transport = transport
        keys = transport.keys
        self._keys = {"twist": keys.twist, "wrench": keys.wrench, "telemetry": keys.telemetry,
                      "status": keys.status, "events": keys.events}
        qos = {"twist": QOS_CONTROL, "wrench": QOS_CONTROL, "telemetry": QOS_TELEMETRY,
               "status": QOS_EVENTS, "events": QOS_EVENTS}
        self._pubs: dict[str, Any] = {
            s: transport.raw_publisher(self._keys[s], qos[s]) for s in STREAMS if s not in inbound
        }
        for s in inbound:
            transport.subscribe(self._keys[s], self._make_callback(s))
        self.peer_role = peer_role
        self.presence = transport.presence()
        self._control_in = tuple(s for s in inbound if s in CONTROL_STREAMS)

    def _make_callback(self, stream: str) -> Callable[[Any], None]:
        box = self._inboxes[stream]

        def on_sample(sample: Any) -> None:
            import time

            t = time.monotonic_ns()
            try:
                data = sample.payload.to_bytes()
            except Exception:  # noqa: BLE001 - never raise into zenoh
                box.count_internal_error()
                return
            if self.tap is not None:
                self.tap("rx", stream, data, t)
            box.push(data, t)

        return on_sample

    def send(self, stream: str, msg: Any, now_ns: int) -> bool:
        data = self._encode(stream, msg, now_ns)
        if data is None:
            return False
        try:
            self._pubs[stream].put(data)
        except Exception:  # noqa: BLE001 - closed session: count, never raise in the loop
            self.send_errors += 1
            return False
        self.sent += 1
        return True

    def peer_alive(self) -> bool | None:
        """The peer's liveliness token, or (see :meth:`Presence.alive_or_heard`) a valid control message
        from the peer accepted after the token went missing."""
        if self.presence.is_alive(self.peer_role):  # the common case, several times per 1 kHz tick
            return True
        last = None
        for s in self._control_in:
            item = self._inboxes[s].peek()
            if item is not None and (last is None or item.t_recv_ns > last):
                last = item.t_recv_ns
        return self.presence.alive_or_heard(self.peer_role, last)

    def close(self) -> None:
        self.transport.close()


class LoopbackNetwork:
    """In-process network for the lockstep runner: delay +- jitter, loss, cut/restore, seeded.

    ``deliver(now_ns)`` pushes every datagram whose arrival time has come into the receiver's inbox
    (arrival order by arrival time, so jitter larger than the send period reorders, as on a real link).
    """

    def __init__(self, delay_s: float = 0.0, jitter_s: float = 0.0, loss: float = 0.0, seed: int = 0) -> None:
        if delay_s < 0 or jitter_s < 0 or not 0.0 <= loss <= 1.0:
            raise ValueError("need delay_s >= 0, jitter_s >= 0, 0 <= loss <= 1")
        self.delay_s, self.jitter_s, self.loss = delay_s, jitter_s, loss
        self._rng = np.random.default_rng(seed)
        self._queue: list[tuple[int, int, LoopbackLink, str, bytes]] = []
        self._order = itertools.count()
        self._ends: dict[str, LoopbackLink] = {}
        self.cut = False
        self.dropped = 0
        self.delivered = 0

    def endpoint(self, role: str, peer_role: str, inbound: Iterable[str], tap: Tap | None = None) -> LoopbackLink:
        end = LoopbackLink(self, role, peer_role, inbound, tap)
        self._ends[role] = end
        return end

    def set(self, *, delay_s: float | None = None, jitter_s: float | None = None, loss: float | None = None,
            cut: bool | None = None) -> None:
        """Change impairments at run time."""
        if delay_s is not None:
            self.delay_s = delay_s
        if jitter_s is not None:
            self.jitter_s = jitter_s
        if loss is not None:
            self.loss = loss
        if cut is not None:
            self.cut = cut

    def _post(self, src: LoopbackLink, stream: str, data: bytes, now_ns: int) -> None:
        if self.cut or (self.loss > 0.0 and self._rng.random() < self.loss):
            self.dropped += 1
            return
        for end in self._ends.values():
            if end is src or stream not in end._inboxes:
                continue
            delay = self.delay_s
            if self.jitter_s > 0.0:
                delay = max(0.0, delay + self._rng.uniform(-self.jitter_s, self.jitter_s))
            heapq.heappush(self._queue, (now_ns + round(delay * 1e9), next(self._order), end, stream, data))

    def deliver(self, now_ns: int) -> int:
        """Deliver every datagram due by ``now_ns``; returns how many."""
        n = 0
        q = self._queue
        while q and q[0][0] <= now_ns:
            t_arr, _, end, stream, data = heapq.heappop(q)
            if end.tap is not None:
                end.tap("rx", stream, data, t_arr)
            end._inboxes[stream].push(data, t_arr)
            n += 1
        self.delivered += n
        return n

    def alive(self, role: str) -> bool:
        end = self._ends.get(role)
        return end is not None and not end.closed and not self.cut


class LoopbackLink(_LinkBase):
    def __init__(self, net: LoopbackNetwork, role: str, peer_role: str, inbound: Iterable[str],
                 tap: Tap | None) -> None:
        super().__init__(tuple(inbound), tap)
        self.net, self.role, self.peer_role = net, role, peer_role
        self.closed = False

    def send(self, stream: str, msg: Any, now_ns: int) -> bool:
        if self.closed:
            return False
        data = self._encode(stream, msg, now_ns)
        if data is None:
            return False
        self.net._post(self, stream, data, now_ns)
        self.sent += 1
        return True

    def peer_alive(self) -> bool | None:
        return self.net.alive(self.peer_role)

    def close(self) -> None:
        self.closed = True
