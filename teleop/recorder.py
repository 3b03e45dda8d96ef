"""MCAP recording off the hot path: the caller enqueues, a writer thread serialises and writes.

Each station records every wire message it sends and receives (``record_message``: the msgpack bytes as
they went over Zenoh, on a channel named by the key expression) plus internal signals
(``record_signals``: a dict of floats / bools / ints / short numpy arrays, e.g. filter outputs, flags,
thrusts, timing) into one MCAP file.

Hot path: ``record_*`` does a length check, a shallow snapshot (numpy arrays are copied, because
station cores reuse their output buffers) and a ``deque.append``; it never blocks and never does I/O.
The writer thread releases the GIL between small batches so it delays a waiting control loop by about
one batch (any Python thread can otherwise hold the GIL for up to ``sys.getswitchinterval()``, 5 ms by
default). Note for stations: the cyclic GC's full passes are the other source of multi-ms pauses in
the loop thread; ``gc.freeze()`` after start-up removes most of that cost.
When the bounded queue is full the sample is dropped and the drop is counted per channel; the counts
are exposed by :meth:`Recorder.stats` and written into the file (metadata ``omniteleop.drops`` at each
flush when they changed, and ``omniteleop.recorder`` at close).

Crash safety: the writer thread closes the current chunk and flushes the file every
``flush_interval_s`` (0.5 s by default), so a SIGKILL loses at most about that much. Data already
written sits in the OS page cache and survives the death of the process (``fsync`` additionally
protects against power loss, at a cost). A file without a summary section is read by streaming its
records; :func:`teleop.logtools.scan_log` does this and stops cleanly at a torn last record.

File conventions:

* Wire channels: message encoding ``msgpack``, schema encoding ``jsonschema`` with the schema passed in
  ``schemas={topic: json_schema_dict}`` (e.g. from ``schemas/json/*.json``), else ``{"type": "object"}``.
  Channel metadata ``omniteleop.kind = "message"``.
* Signal channels: message encoding ``msgpack`` by default (``json`` selectable). msgpack because it
  keeps float64 exactly and keeps NaN/Inf (a non-finite value is precisely what a safety log must show,
  and strict JSON cannot carry it), it is the codec of the wire messages already, and it encodes a
  typical sample ~3x faster than ``json`` (2.2 vs 7.3 us). In ``json`` mode NaN/Inf are written as the
  non-standard tokens ``NaN``/``Infinity`` (Python's ``json`` reads them back). The JSON Schema is
  inferred from the first sample (``number`` / ``boolean`` / ``array of number``). Channel metadata
  ``omniteleop.kind = "signals"``.
* Log time = publish time = the ``t_ns`` the caller passes (default ``time.time_ns()`` at enqueue).
"""

from __future__ import annotations

import atexit
import collections
import json
import logging
import os
import threading
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import msgpack
import numpy as np
from mcap.writer import CompressionType, Writer

from teleop.config import doc

__all__ = ["PERMISSIVE_SCHEMA", "Recorder", "RecorderConfig", "RecorderStats", "infer_signal_schema"]

log = logging.getLogger(__name__)

PERMISSIVE_SCHEMA: dict[str, Any] = {"type": "object"}
KIND_KEY = "omniteleop.kind"
FORMAT_VERSION = "1"
_MSG, _SIG = 0, 1
_LIVE: weakref.WeakSet[Recorder] = weakref.WeakSet()  # closed at normal interpreter exit
_BATCH = 64  # samples written between GIL releases of the writer thread (~0.2-0.5 ms of work)
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


@dataclass(frozen=True)
class RecorderConfig:
    queue_size: int = field(default=50_000, metadata=doc("bounded queue length [samples]; full: drop, count"))
    flush_interval_s: float = field(default=0.5, metadata=doc("close the chunk and flush this often [s]"))
    poll_interval_s: float = field(default=0.005, metadata=doc("writer sleep when the queue is empty [s]"))
    compression: Literal["zstd", "lz4", "none"] = field(default="zstd", metadata=doc("chunk compression"))
    chunk_size: int = field(default=1 << 20, metadata=doc("max uncompressed chunk size [bytes]"))
    fsync: bool = field(default=False, metadata=doc("fsync at every flush (power-loss safety; costs I/O)"))
    signal_encoding: Literal["msgpack", "json"] = field(default="msgpack", metadata=doc("signal encoding"))

    def __post_init__(self) -> None:
        if self.queue_size < 1 or self.chunk_size < 1:
            raise ValueError("queue_size and chunk_size must be >= 1")
        if not (0.0 < self.flush_interval_s <= 1.0):
            raise ValueError("flush_interval_s must be in (0, 1] s (crash loss bound)")
        if not (0.0 < self.poll_interval_s <= self.flush_interval_s):
            raise ValueError("poll_interval_s must be in (0, flush_interval_s]")


@dataclass(frozen=True)
class RecorderStats:
    written: int  # samples written to the file
    dropped: int  # samples dropped (queue full, recorder closed, unencodable, write error)
    dropped_by_channel: dict[str, int]  # drops per topic / signal channel
    queued: int  # samples waiting in the queue
    flushes: int  # chunk flushes so far
    error: str | None  # first file write error, if any: recording stopped (later samples are dropped)
    encode_error: str | None  # last signal sample that could not be encoded (dropped, recording goes on)


class _EncodeError(Exception):
    """A signal sample could not be serialised (the cause is chained)."""


def _snapshot(values: dict[str, Any], _nd: type = np.ndarray) -> dict[str, Any]:
    # ndarray.copy() rather than tolist(): ~0.3 us dearer for a typical sample, but numpy arrays are not
    # tracked by the cyclic GC while lists are, and GC passes over a backlog are the long pauses.
    return {k: (v.copy() if type(v) is _nd else v) for k, v in values.items()}


def _np_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot serialise {type(obj).__name__}")


def infer_signal_schema(name: str, values: dict[str, Any]) -> dict[str, Any]:
    """JSON Schema for a signals dict, from one sample."""
    props: dict[str, Any] = {}
    for k, v in values.items():
        if isinstance(v, bool | np.bool_):
            props[k] = {"type": "boolean"}
        elif isinstance(v, int | float | np.number):
            props[k] = {"type": "number"}
        elif isinstance(v, np.ndarray | list | tuple):
            props[k] = {"type": "array", "items": {"type": "number"}}
        elif isinstance(v, str):
            props[k] = {"type": "string"}
        else:
            props[k] = {}
    return {"title": name, "type": "object", "properties": props}


class Recorder:
    """Records wire messages and internal signals to an MCAP file from any thread, without blocking.

    ``Recorder(path, config, schemas={topic: json_schema}, metadata={"station": "aerial", ...})``;
    use as a context manager or call :meth:`close` (drains the queue, writes the summary).
    """

    def __init__(
        self,
        path: str | Path,
        config: RecorderConfig | None = None,
        *,
        schemas: dict[str, dict[str, Any]] | None = None,
        metadata: dict[str, Any] | None = None,
    ) -> None:
        self.config = cfg = config or RecorderConfig()
        self.path = Path(path)
        self._schemas = dict(schemas or {})
        self._q: collections.deque = collections.deque()
        self._maxlen = cfg.queue_size
        self._drop_lock = threading.Lock()
        self._drops: dict[str, int] = {}
        self._drops_written: dict[str, int] = {}
        self._closed = False
        self._stop = threading.Event()
        self._channels: dict[tuple[int, str], int] = {}
        self._seq: dict[int, int] = {}
        self._written = 0
        self._flushes = 0
        self._error: str | None = None
        self._encode_error: str | None = None
        self._bad_channels: set[str] = set()
        self._fh = open(self.path, "wb")  # owned by the writer thread until close()
        self._writer = Writer(self._fh, chunk_size=cfg.chunk_size, compression=_COMPRESSION[cfg.compression])
        self._writer.start(profile="", library="omniteleop")
        meta = {
            "format_version": FORMAT_VERSION,
            "signal_encoding": cfg.signal_encoding,
            "started_unix_ns": str(time.time_ns()),
        }
        meta.update({str(k): str(v) for k, v in (metadata or {}).items()})
        self._writer.add_metadata("omniteleop.recording", meta)
        self._fh.flush()
        self._thread = threading.Thread(target=self._run, name=f"recorder:{self.path.name}", daemon=True)
        self._thread.start()
        _LIVE.add(self)

    # ---- hot path (any thread) -------------------------------------------------------------------
    def record_message(self, topic: str, payload: bytes, t_ns: int | None = None) -> bool:
        """Enqueue one wire message (msgpack bytes). Returns False if it was dropped (and counted)."""
        if self._closed or len(self._q) >= self._maxlen:
            self._drop(topic)
            return False
        if type(payload) is not bytes:
            payload = bytes(payload)
        self._q.append((_MSG, topic, payload, time.time_ns() if t_ns is None else t_ns))
        return True

    def record_signals(self, channel: str, values: dict[str, Any], t_ns: int | None = None) -> bool:
        """Enqueue a signals dict (arrays are copied). Returns False if it was dropped (and counted)."""
        if self._closed or len(self._q) >= self._maxlen:
            self._drop(channel)
            return False
        self._q.append((_SIG, channel, _snapshot(values), time.time_ns() if t_ns is None else t_ns))
        return True

    def _drop(self, name: str) -> None:
        with self._drop_lock:
            self._drops[name] = self._drops.get(name, 0) + 1

    # ---- inspection / shutdown -------------------------------------------------------------------
    @property
    def dropped(self) -> int:
        with self._drop_lock:
            return sum(self._drops.values())

    def stats(self) -> RecorderStats:
        with self._drop_lock:
            drops = dict(self._drops)
        return RecorderStats(
            self._written,
            sum(drops.values()),
            drops,
            len(self._q),
            self._flushes,
            self._error,
            self._encode_error,
        )

    def close(self, timeout_s: float = 10.0) -> RecorderStats:
        """Drain the queue, write final metadata + summary, close the file. Idempotent, never raises."""
        if not self._closed:
            self._closed = True
            self._stop.set()
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.error("recorder %s: writer did not finish within %.1f s", self.path, timeout_s)
            else:  # a sample that raced with close() after the final drain: count it, never lose silently
                while self._q:
                    self._drop(self._q.popleft()[1])
        return self.stats()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- writer thread ---------------------------------------------------------------------------
    def _run(self) -> None:
        cfg = self.config
        next_flush = time.monotonic() + cfg.flush_interval_s
        while True:
            n = self._drain(max_items=_BATCH)
            if time.monotonic() >= next_flush:
                self._flush()
                next_flush = time.monotonic() + cfg.flush_interval_s
            if self._stop.is_set() and not self._q:
                break
            if n == 0:
                self._stop.wait(cfg.poll_interval_s)
            else:
                time.sleep(0)  # release the GIL between batches: a waiting control loop runs now
        self._finish()

    def _drain(self, max_items: int) -> int:
        q, n = self._q, 0
        while q and n < max_items:
            kind, name, data, t_ns = q.popleft()
            n += 1
            if self._error is not None:
                self._drop(name)
                continue
            try:
                self._write(kind, name, data, t_ns)
            except _EncodeError as exc:  # one bad sample: drop and count it, keep recording
                self._drop(name)
                self._encode_error = f"{name}: {exc.__cause__!r}"
                if name not in self._bad_channels:  # warn on state change, not every sample
                    self._bad_channels.add(name)
                    log.warning(
                        "recorder %s: dropping unencodable samples: %s", self.path, self._encode_error
                    )
            except Exception as exc:  # disk full, I/O error...: stop writing, keep counting
                self._error = f"{type(exc).__name__}: {exc}"
                log.error("recorder %s: write failed, recording stopped: %s", self.path, self._error)
                self._drop(name)
        return n

    def _write(self, kind: int, name: str, data: Any, t_ns: int) -> None:
        cid = self._channels.get((kind, name))
        if cid is None:
            cid = self._register(kind, name, data)
        if kind == _SIG:
            try:
                if self.config.signal_encoding == "msgpack":
                    data = msgpack.packb(data, default=_np_default)
                else:
                    data = json.dumps(data, default=_np_default).encode()
            except (TypeError, ValueError, OverflowError) as exc:
                raise _EncodeError from exc
        seq = self._seq[cid] = self._seq[cid] + 1
        self._writer.add_message(channel_id=cid, log_time=t_ns, data=data, publish_time=t_ns, sequence=seq)
        self._written += 1

    def _register(self, kind: int, name: str, data: Any) -> int:
        if kind == _MSG:
            schema = self._schemas.get(name, PERMISSIVE_SCHEMA)
            encoding, meta = "msgpack", {KIND_KEY: "message"}
        else:
            schema = infer_signal_schema(name, data)
            encoding, meta = self.config.signal_encoding, {KIND_KEY: "signals"}
        sid = self._writer.register_schema(
            name=str(schema.get("title", name)), encoding="jsonschema", data=json.dumps(schema).encode()
        )
        cid = self._writer.register_channel(
            topic=name, message_encoding=encoding, schema_id=sid, metadata=meta
        )
        self._channels[(kind, name)] = cid
        self._seq[cid] = 0
        return cid

    def _flush(self) -> None:
        if self._error is not None:
            return
        try:
            with self._drop_lock:
                drops = dict(self._drops)
            if drops != self._drops_written:
                self._writer.add_metadata("omniteleop.drops", _drop_meta(drops))
                self._drops_written = drops
            self._writer.flush()
            if self.config.fsync:
                os.fsync(self._fh.fileno())
            self._flushes += 1
        except Exception as exc:
            self._error = f"{type(exc).__name__}: {exc}"
            log.error("recorder %s: flush failed: %s", self.path, self._error)

    def _finish(self) -> None:
        try:
            if self._error is None:
                with self._drop_lock:
                    drops = dict(self._drops)
                meta = _drop_meta(drops)
                meta.update(
                    {
                        "complete": "true",
                        "written": str(self._written),
                        "stopped_unix_ns": str(time.time_ns()),
                    }
                )
                self._writer.add_metadata("omniteleop.recorder", meta)
                self._writer.finish()
        except Exception as exc:
            self._error = self._error or f"{type(exc).__name__}: {exc}"
            log.error("recorder %s: finish failed: %s", self.path, self._error)
        finally:
            try:
                self._fh.close()
            except OSError:
                pass


def _drop_meta(drops: dict[str, int]) -> dict[str, str]:
    meta = {"dropped_total": str(sum(drops.values()))}
    meta.update({f"dropped/{k}": str(v) for k, v in sorted(drops.items())})
    return meta


@atexit.register
def _close_all() -> None:
    """A normal exit without close() still finalises the files (SIGTERM needs a handler in the station)."""
    for rec in list(_LIVE):
        rec.close()
