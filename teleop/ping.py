"""``teleop ping``: command -> feedback round trips with the real schemas, keys and QoS.

The server (aerial side) answers every TwistCommand with a FeedbackWrench from the subscriber callback;
the client (master side) sends one command, waits for its feedback, and repeats at ``rate_hz``. Both
sides stamp and echo, so each one's :class:`LatencyTracker` yields RTT, offset and one-way delays.
"""

from __future__ import annotations

import threading
import time
from dataclasses import asdict, dataclass

from schemas import FeedbackWrench, TwistCommand
from teleop.inbox import Inbox
from teleop.latency import LatencyReport, LatencyTracker
from teleop.transport import QOS_CONTROL, Transport

_PROBE = TwistCommand(engaged=False, mode="full", xi_world=(0.0,) * 6)
_ANSWER = FeedbackWrench()


class PingServer:
    """Echoes commands as feedback; ``report()`` is the server-side view of the link."""

    def __init__(self, transport: Transport) -> None:
        self.tracker = LatencyTracker()
        self._lock = threading.Lock()
        self._pub = transport.publisher(transport.keys.wrench, QOS_CONTROL, self.tracker)
        self.inbox = Inbox(TwistCommand)
        transport.subscribe(transport.keys.twist, self._on_sample)
        self.answered = 0

    def _on_sample(self, sample: object) -> None:
        # Answer first; everything the answer does not need comes after the put. take() marks the
        # answered command consumed; should another callback (a second link) store a newer one before it,
        # take() consumes that one instead, which its own callback answers: only the overwritten count
        # can be off by one.
        try:
            item = self.inbox.on_sample(sample)
            if item is None:  # rejected: counted in inbox.stats
                return
            stamp, t_recv = item.msg.stamp, item.t_recv_ns
            tracker = self.tracker
            tracker.echo_incoming(stamp, t_recv)  # only stamp_outgoing reads this: no lock needed
            answered = self._pub.publish(_ANSWER)
            self.inbox.take()
            with self._lock:  # report() reads the samples from another thread
                tracker.sample_incoming(stamp, t_recv)
                self.answered += answered
        except Exception:  # noqa: BLE001 - never raise into zenoh
            pass

    def report(self) -> LatencyReport:
        with self._lock:
            return self.tracker.report()


@dataclass(frozen=True)
class PingResult:
    sent: int
    received: int
    timeouts: int
    decode_errors: int
    report: LatencyReport

    def to_dict(self) -> dict:
        return asdict(self)


def run_client(transport: Transport, *, count: int = 1000, rate_hz: float = 200.0, timeout_s: float = 0.5,
               wait_peer_s: float = 10.0) -> PingResult:
    """Send ``count`` commands (one in flight at a time) and collect the latency report."""
    tracker = LatencyTracker(window=max(8, min(count, 4096)))
    got = threading.Event()
    inbox = Inbox(FeedbackWrench)

    def on_sample(sample: object) -> None:
        inbox.on_sample(sample)
        got.set()

    transport.subscribe(transport.keys.wrench, on_sample)
    pub = transport.publisher(transport.keys.twist, QOS_CONTROL, tracker)
    presence = transport.presence()
    presence.wait("ping-server", True, wait_peer_s)
    _await_route(pub, got, inbox, wait_peer_s)
    period = 1.0 / rate_hz if rate_hz > 0 else 0.0
    received = timeouts = 0
    next_t = time.monotonic()
    for _ in range(count):
        got.clear()
        pub.publish(_PROBE)
        if got.wait(timeout_s):
            item = inbox.take()
            if item is not None:
                tracker.on_incoming(item.msg.stamp, item.t_recv_ns)
                received += 1
        else:
            timeouts += 1
        if period:
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_t = time.monotonic()
    return PingResult(count, received, timeouts, inbox.stats.decode_errors, tracker.report())


def _await_route(pub: object, got: threading.Event, inbox: object, wait_s: float) -> None:
    """Warm up until one probe comes back, so the measured run does not include route setup."""
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        got.clear()
        pub.publish(_PROBE)  # type: ignore[attr-defined]
        if got.wait(0.05):
            inbox.take()  # type: ignore[attr-defined]
            return
    raise TimeoutError(f"no ping server answered within {wait_s:.1f} s")
