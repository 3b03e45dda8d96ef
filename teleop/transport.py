"""Zenoh transport: session from a typed config, key expressions, QoS presets, stamped publishers,
latest-value inboxes and liveliness-based peer presence (DESIGN.md sections 1, 2 and 6).

Always use :class:`Transport` as a context manager (or call ``close()``): a zenoh-python process that
ends with an open session can hang on exit, so every open session is also closed at interpreter exit.
"""

from __future__ import annotations

import atexit
import json
import threading
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import zenoh

from schemas import Stamp, encode
from teleop.config import doc
from teleop.inbox import Inbox, InboxStats, Received
from teleop.latency import LatencyTracker

__all__ = [
    "QOS_CONTROL", "QOS_CONTROL_RELIABLE", "QOS_EVENTS", "QOS_TELEMETRY", "Inbox", "InboxStats", "Keys",
    "Presence", "QoS", "Received", "StampedPublisher", "Transport", "TransportError", "ZenohConfig",
    "zenoh_config",
]


@dataclass(frozen=True)
class ZenohConfig:
    """How to open the Zenoh session. ``config_file`` (JSON5) is loaded first; these fields override it."""

    mode: Literal["peer", "client", "router"] = field(default="peer", metadata=doc("zenoh node mode"))
    connect: tuple[str, ...] = field(default=(), metadata=doc("endpoints to connect to (tcp/10.0.0.2:7447)"))
    listen: tuple[str, ...] = field(default=(), metadata=doc("endpoints to listen on (empty: zenoh default)"))
    multicast_scouting: bool = field(default=False, metadata=doc("UDP multicast discovery (off: explicit)"))
    lease_s: float = field(default=1.0, metadata=doc("link lease: a silent peer is dropped after this [s]"))
    keep_alive: int = field(default=4, metadata=doc("keep-alive messages per lease"))
    config_file: str = field(default="", metadata=doc("zenoh JSON5 file applied before these"))
    tls_root_ca: str = field(default="", metadata=doc("TLS: root CA certificate file (PEM)"))
    tls_listen_certificate: str = field(default="", metadata=doc("TLS: certificate presented when listening"))
    tls_listen_private_key: str = field(default="", metadata=doc("TLS: private key when listening"))
    tls_connect_certificate: str = field(default="", metadata=doc("mTLS: client certificate when connecting"))
    tls_connect_private_key: str = field(default="", metadata=doc("mTLS: client private key when connecting"))
    tls_enable_mtls: bool = field(default=False, metadata=doc("require client certificates (mutual TLS)"))

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"mode must be peer, client or router, got {self.mode!r}")
        if not self.lease_s > 0:
            raise ValueError(f"lease_s must be > 0, got {self.lease_s}")
        if self.keep_alive < 1:
            raise ValueError("keep_alive must be >= 1")

    @classmethod
    def from_file(cls, path: str | Path, **overrides: Any) -> ZenohConfig:
        """Typed view of a zenoh JSON5 file (mode, endpoints, scouting, lease), plus overrides."""
        try:
            zc = zenoh.Config.from_file(str(path))
        except Exception as exc:  # noqa: BLE001 - zenoh raises ZError for both I/O and syntax
            raise ValueError(f"cannot load zenoh config {path}: {exc}") from None
        get = lambda key: json.loads(zc.get_json(key))
        endpoints = lambda v, mode: tuple(v.get(mode, []) if isinstance(v, dict) else (v or []))
        mode = get("mode") or "peer"
        lease = (get("transport/link/tx/lease") or 1000) / 1000.0
        values: dict[str, Any] = dict(
            mode=mode,
            connect=endpoints(get("connect/endpoints"), mode),
            listen=endpoints(get("listen/endpoints"), mode),
            multicast_scouting=bool(get("scouting/multicast/enabled")),
            lease_s=lease,
            keep_alive=int(get("transport/link/tx/keep_alive") or 4),
            config_file=str(path),
        )
        values.update(overrides)
        return cls(**values)


def zenoh_config(cfg: ZenohConfig) -> zenoh.Config:
    """Build the zenoh.Config (raises ValueError naming the bad setting)."""
    zc = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    settings: list[tuple[str, Any]] = [
        ("mode", cfg.mode),
        ("scouting/multicast/enabled", cfg.multicast_scouting),
        ("transport/link/tx/lease", int(round(cfg.lease_s * 1000))),
        ("transport/link/tx/keep_alive", cfg.keep_alive),
    ]
    if cfg.connect:
        settings.append(("connect/endpoints", list(cfg.connect)))
    if cfg.listen:
        settings.append(("listen/endpoints", list(cfg.listen)))
    tls = {
        "root_ca_certificate": cfg.tls_root_ca,
        "listen_certificate": cfg.tls_listen_certificate,
        "listen_private_key": cfg.tls_listen_private_key,
        "connect_certificate": cfg.tls_connect_certificate,
        "connect_private_key": cfg.tls_connect_private_key,
    }
    settings += [(f"transport/link/tls/{k}", v) for k, v in tls.items() if v]
    if cfg.tls_enable_mtls:
        settings.append(("transport/link/tls/enable_mtls", True))
    for key, value in settings:
        try:
            zc.insert_json5(key, json.dumps(value))
        except Exception as exc:  # noqa: BLE001
            raise ValueError(f"zenoh config {key}={value!r} rejected: {exc}") from None
    return zc


@dataclass(frozen=True)
class Keys:
    """Key expressions of one vehicle's streams."""

    vehicle_id: str

    def __post_init__(self) -> None:
        if not self.vehicle_id or any(c in self.vehicle_id for c in "/*$?#@ "):
            raise ValueError(f"invalid vehicle id {self.vehicle_id!r}")

    @property
    def root(self) -> str:
        return f"omniteleop/{self.vehicle_id}"

    twist = property(lambda self: f"{self.root}/cmd/twist")
    wrench = property(lambda self: f"{self.root}/feedback/wrench")
    telemetry = property(lambda self: f"{self.root}/telemetry")
    status = property(lambda self: f"{self.root}/status")
    events = property(lambda self: f"{self.root}/events")

    def alive(self, role: str = "*") -> str:
        return f"{self.root}/alive/{role}"


@dataclass(frozen=True)
class QoS:
    """Per-stream quality of service."""

    priority: zenoh.Priority
    express: bool
    congestion: zenoh.CongestionControl
    reliable: bool


# Control streams: newest wins, never queue behind old data (DESIGN.md section 8).
QOS_CONTROL = QoS(zenoh.Priority.REAL_TIME, True, zenoh.CongestionControl.DROP, reliable=False)
QOS_CONTROL_RELIABLE = QoS(zenoh.Priority.REAL_TIME, True, zenoh.CongestionControl.DROP, reliable=True)
QOS_TELEMETRY = QoS(zenoh.Priority.DATA_LOW, False, zenoh.CongestionControl.DROP, reliable=False)
QOS_EVENTS = QoS(zenoh.Priority.INTERACTIVE_LOW, False, zenoh.CongestionControl.BLOCK, reliable=True)


class StampedPublisher:
    """Publishes schema messages with consecutive seq and a latency stamp. ``publish`` never raises."""

    def __init__(self, pub: zenoh.Publisher, tracker: LatencyTracker | None = None) -> None:
        self._pub = pub
        self.tracker = tracker
        self.seq = 0
        self.sent = 0
        self.send_errors = 0

    def publish(self, msg: Any, now_ns: int | None = None) -> bool:
        now = time.monotonic_ns() if now_ns is None else now_ns
        tr = self.tracker
        stamp = tr.stamp_outgoing(self.seq, now) if tr is not None else _plain_stamp(self.seq, now)
        self.seq += 1
        try:
            self._pub.put(encode(msg, stamp))
        except Exception:  # noqa: BLE001 - closed session or bad message: count, never raise in the loop
            self.send_errors += 1
            return False
        self.sent += 1
        return True


def _plain_stamp(seq: int, now_ns: int) -> Stamp:
    return Stamp.trusted(int(seq), int(now_ns))


class Presence:
    """Tracks which roles' liveliness tokens exist; ``on_change(role, alive)`` runs in zenoh's thread."""

    def __init__(self, on_change: Callable[[str, bool], None] | None = None) -> None:
        self._alive: dict[str, bool] = {}
        self._changed_ns: dict[str, int] = {}
        self._cond = threading.Condition()
        self._on_change = on_change

    def on_sample(self, sample: Any) -> None:
        try:
            role = str(sample.key_expr).rsplit("/", 1)[-1]
            alive = sample.kind == zenoh.SampleKind.PUT
            with self._cond:
                self._alive[role] = alive
                self._changed_ns[role] = time.monotonic_ns()
                self._cond.notify_all()
            if self._on_change is not None:
                self._on_change(role, alive)
        except Exception:  # noqa: BLE001 - never raise into zenoh
            pass

    def is_alive(self, role: str) -> bool:
        return self._alive.get(role, False)

    def changed_ns(self, role: str) -> int | None:
        """Monotonic time of the last change seen for ``role``."""
        return self._changed_ns.get(role)

    def wait(self, role: str, alive: bool = True, timeout_s: float = 5.0) -> bool:
        """Block until ``role`` is (or is not) alive; False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: self._alive.get(role, False) == alive, timeout=timeout_s)


_OPEN: weakref.WeakSet[Transport] = weakref.WeakSet()


@atexit.register
def _close_all() -> None:
    for t in list(_OPEN):
        t.close()


class TransportError(OSError):
    """The zenoh session could not be opened (endpoint in use, unreachable, bad TLS files, ...)."""


class Transport:
    """One Zenoh session for one station: ``with Transport(cfg, vehicle_id, role) as t: ...``."""

    def __init__(self, cfg: ZenohConfig, vehicle_id: str = "vehicle0", role: str = "") -> None:
        self.cfg = cfg
        self.keys = Keys(vehicle_id)
        if role and any(c in role for c in "/*$?#@ "):
            raise ValueError(f"invalid role {role!r}")
        self.role = role
        zc = zenoh_config(cfg)
        try:
            self.session = zenoh.open(zc)
        except Exception as exc:  # noqa: BLE001 - zenoh.ZError carries the reason
            raise TransportError(f"cannot open zenoh session ({cfg.mode}, listen={list(cfg.listen)}, "
                                 f"connect={list(cfg.connect)}): {exc}") from None
        self._entities: list[Any] = []
        self._closed = False
        _OPEN.add(self)
        if role:
            self._entities.append(self.session.liveliness().declare_token(self.keys.alive(role)))

    def publisher(
        self, key: str, qos: QoS = QOS_CONTROL, tracker: LatencyTracker | None = None
    ) -> StampedPublisher:
        pub = self.session.declare_publisher(
            key, priority=qos.priority, express=qos.express, congestion_control=qos.congestion,
            reliability=zenoh.Reliability.RELIABLE if qos.reliable else zenoh.Reliability.BEST_EFFORT,
        )
        self._entities.append(pub)
        return StampedPublisher(pub, tracker)

    def inbox(self, key: str, expect: type, **kw: Any) -> Inbox:
        """Latest-value inbox fed by a subscriber on ``key``."""
        box = Inbox(expect, **kw)
        self.subscribe(key, box.on_sample)
        return box

    def subscribe(self, key: str, callback: Callable[[Any], None]) -> None:
        """Raw subscriber (the callback runs in zenoh's thread and must not raise or block)."""
        self._entities.append(self.session.declare_subscriber(key, callback))

    def presence(self, on_change: Callable[[str, bool], None] | None = None) -> Presence:
        pres = Presence(on_change)
        sub = self.session.liveliness().declare_subscriber(self.keys.alive("*"), pres.on_sample, history=True)
        self._entities.append(sub)
        return pres

    def close(self) -> None:
        """Undeclare everything and close the session. Idempotent, never raises."""
        if self._closed:
            return
        self._closed = True
        for ent in reversed(self._entities):
            try:
                ent.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self._entities.clear()
        try:
            self.session.close()
        except Exception:  # noqa: BLE001
            pass
        _OPEN.discard(self)

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
