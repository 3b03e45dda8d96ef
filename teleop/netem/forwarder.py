"""Userspace link emulator: forwards IP packets between two TUN devices through two `Scheduler`s.

Run as a process (`python -m teleop.netem.forwarder --dev tunA tunB --ctl SOCK`). It creates both TUN
devices in its own network namespace, prints `READY` on stdout, and the parent then moves each device
into a test namespace (the open file descriptors keep working across the move). Packets read from
device A are written to device B after the A->B impairment, and vice versa.

Control is a unix stream socket speaking one JSON object per line:
  {"op": "set", "dir": "ab" | "ba" | "both", "impairment": {...Impairment fields...}}  -> {"ok": true}
  {"op": "stats"}                                                     -> {"ok": true, "ab": {...}, ...}
A `set` with cut=true also flushes the packets in flight in that direction. Used when the kernel has no
`sch_netem` (see `teleop.netem.tc.netem_available`).
"""

from __future__ import annotations

import argparse
import fcntl
import heapq
import itertools
import json
import os
import selectors
import socket
import struct
import sys
import time
from dataclasses import dataclass, field

from teleop.netem.impairment import Impairment, Scheduler

_TUNSETIFF = 0x400454CA
_IFF_TUN = 0x0001
_IFF_NO_PI = 0x1000


def open_tun(name: str) -> int:
    """Create (or attach to) TUN device `name` without packet info headers; returns a non-blocking fd."""
    if len(name) > 15:
        raise ValueError(f"interface name {name!r} is longer than 15 characters")
    fd = os.open("/dev/net/tun", os.O_RDWR | os.O_NONBLOCK)
    try:
        fcntl.ioctl(fd, _TUNSETIFF, struct.pack("16sH", name.encode(), _IFF_TUN | _IFF_NO_PI))
    except OSError:
        os.close(fd)
        raise
    return fd


@dataclass
class Direction:
    """One direction of the link: source fd, destination fd, scheduler and in-flight heap."""

    src: int
    dst: int
    scheduler: Scheduler
    heap: list[tuple[float, int, bytes]] = field(default_factory=list)
    rx: int = 0
    tx: int = 0

    def stats(self) -> dict[str, int]:
        return {"rx": self.rx, "tx": self.tx, "queued": len(self.heap), **self.scheduler.drops}


class Forwarder:
    def __init__(self, fd_a: int, fd_b: int, ctl_path: str, impairment: Impairment) -> None:
        self.dirs = {
            "ab": Direction(fd_a, fd_b, Scheduler(impairment)),
            "ba": Direction(fd_b, fd_a, Scheduler(impairment.replace(seed=impairment.seed + 1))),
        }
        self._seq = itertools.count()
        self._sel = selectors.DefaultSelector()
        self._ctl = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._ctl.bind(ctl_path)
        self._ctl.listen(4)
        self._ctl.setblocking(False)
        self._sel.register(self._ctl, selectors.EVENT_READ, ("accept", None))
        for d in self.dirs.values():
            self._sel.register(d.src, selectors.EVENT_READ, ("tun", d))
        self._buffers: dict[socket.socket, bytes] = {}

    def run(self) -> None:
        while True:
            now = time.monotonic()
            self._flush_due(now)
            deadlines = [d.heap[0][0] for d in self.dirs.values() if d.heap]
            timeout = max(0.0, min(deadlines) - time.monotonic()) if deadlines else None
            for key, _ in self._sel.select(timeout):
                kind, obj = key.data
                if kind == "tun":
                    self._read_tun(obj)
                elif kind == "accept":
                    conn, _ = self._ctl.accept()
                    self._buffers[conn] = b""
                    self._sel.register(conn, selectors.EVENT_READ, ("ctl", conn))
                else:
                    self._read_ctl(obj)

    def _read_tun(self, d: Direction) -> None:
        while True:
            try:
                packet = os.read(d.src, 65536)
            except BlockingIOError:
                return
            d.rx += 1
            release = d.scheduler.release_time(time.monotonic(), len(packet), len(d.heap))
            if release is not None:
                heapq.heappush(d.heap, (release, next(self._seq), packet))

    def _flush_due(self, now: float) -> None:
        for d in self.dirs.values():
            while d.heap and d.heap[0][0] <= now:
                _, _, packet = heapq.heappop(d.heap)
                try:
                    os.write(d.dst, packet)
                    d.tx += 1
                except OSError:  # destination device down or full: the packet is lost, like on a wire
                    d.scheduler.drops["queue"] += 1

    def _read_ctl(self, conn: socket.socket) -> None:
        data = conn.recv(65536)
        if not data:
            self._sel.unregister(conn)
            self._buffers.pop(conn, None)
            conn.close()
            return
        buf = self._buffers[conn] + data
        *lines, self._buffers[conn] = buf.split(b"\n")
        for line in lines:
            try:
                reply = self._handle(json.loads(line))
            except Exception as exc:  # a bad request is answered, never kills the link
                reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
            conn.sendall(json.dumps(reply).encode() + b"\n")

    def _handle(self, request: dict) -> dict:
        op = request.get("op")
        if op == "stats":
            return {"ok": True, **{name: d.stats() for name, d in self.dirs.items()}}
        if op == "set":
            names = {"ab": ["ab"], "ba": ["ba"], "both": ["ab", "ba"]}[request.get("dir", "both")]
            imp = Impairment.from_dict(request["impairment"])
            for name in names:
                d = self.dirs[name]
                d.scheduler.update(imp if name == "ab" else imp.replace(seed=imp.seed + 1))
                if imp.cut:
                    d.scheduler.drops["cut"] += len(d.heap)
                    d.heap.clear()
            return {"ok": True}
        raise ValueError(f"unknown op {op!r}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dev", nargs=2, required=True, metavar=("A", "B"), help="TUN device names")
    parser.add_argument("--ctl", required=True, help="unix control socket path")
    parser.add_argument("--impairment", default="{}", help="initial Impairment as JSON (both directions)")
    args = parser.parse_args(argv)
    fd_a, fd_b = open_tun(args.dev[0]), open_tun(args.dev[1])
    forwarder = Forwarder(fd_a, fd_b, args.ctl, Impairment.from_dict(json.loads(args.impairment)))
    print("READY", flush=True)
    try:
        forwarder.run()
    except KeyboardInterrupt:
        pass
    finally:
        sys.stdout.flush()


if __name__ == "__main__":
    main()
