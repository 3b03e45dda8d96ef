"""Loopback fallback without root: a UDP relay on 127.0.0.1 applying the same `Impairment` model.

    with UdpImpairProxy(target=("127.0.0.1", 7447), impairment=Impairment(delay_ms=20)) as proxy:
        connect to ("127.0.0.1", proxy.port) instead of the target; proxy.set(...); proxy.cut()

Every client address gets its own upstream socket, so replies find their way back; "ab" is client ->
target, "ba" is target -> client. What it cannot model, compared with namespaces:
- only UDP (a TCP byte stream cannot be dropped or reordered per packet without breaking TCP; use
  namespaces for TCP-over-lossy-link results);
- the applications must be pointed at the proxy port (a real link is transparent);
- no IP-level effects (MTU, ICMP, the kernel's own TCP retransmission over the impaired path).
"""

from __future__ import annotations

import heapq
import itertools
import selectors
import socket
import threading
import time

from teleop.netem.impairment import Impairment, Scheduler


class UdpImpairProxy:
    def __init__(self, target: tuple[str, int], impairment: Impairment | None = None,
                 listen: tuple[str, int] = ("127.0.0.1", 0)) -> None:
        imp = impairment or Impairment()
        self.target = target
        self._lock = threading.Lock()
        self._current = {"ab": imp, "ba": imp}
        self._sched = {"ab": Scheduler(imp), "ba": Scheduler(imp.replace(seed=imp.seed + 1))}
        self._heap: list[tuple[float, int, socket.socket, bytes, tuple[str, int] | None]] = []
        self._seq = itertools.count()
        self._front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._front.bind(listen)
        self._front.setblocking(False)
        self.port = self._front.getsockname()[1]
        self._upstream: dict[tuple[str, int], socket.socket] = {}
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._front, selectors.EVENT_READ, None)
        self._wake_r, self._wake_w = socket.socketpair()
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="udp-impair-proxy", daemon=True)
        self._thread.start()

    def set(self, impairment: Impairment, direction: str = "both") -> None:
        with self._lock:
            for d in ("ab", "ba") if direction == "both" else (direction,):
                self._current[d] = impairment
                seeded = impairment if d == "ab" else impairment.replace(seed=impairment.seed + 1)
                self._sched[d].update(seeded)
                if impairment.cut:
                    self._heap = [item for item in self._heap if (item[4] is None) != (d == "ab")]
                    heapq.heapify(self._heap)

    def cut(self) -> None:
        for d in ("ab", "ba"):
            cur = self._current[d]
            self.set(cur.replace(cut=True), d)
            self._current[d] = cur

    def restore(self) -> None:
        for d in ("ab", "ba"):
            self.set(self._current[d].replace(cut=False), d)

    def close(self) -> None:
        self._stop = True
        self._wake_w.send(b"x")
        self._thread.join(timeout=5)
        for sock in [self._front, self._wake_r, self._wake_w, *self._upstream.values()]:
            sock.close()

    def __enter__(self) -> UdpImpairProxy:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _schedule(self, direction: str, out: socket.socket, data: bytes,
                  dest: tuple[str, int] | None) -> None:
        with self._lock:
            queued = sum(1 for item in self._heap if (item[4] is None) == (direction == "ab"))
            release = self._sched[direction].release_time(time.monotonic(), len(data), queued)
            if release is not None:
                heapq.heappush(self._heap, (release, next(self._seq), out, data, dest))

    def _run(self) -> None:
        while not self._stop:
            with self._lock:
                now = time.monotonic()
                due = []
                while self._heap and self._heap[0][0] <= now:
                    due.append(heapq.heappop(self._heap))
                timeout = max(0.0, self._heap[0][0] - now) if self._heap else None
            for _, _, out, data, dest in due:
                try:
                    out.sendto(data, dest) if dest else out.send(data)
                except OSError:
                    pass  # target gone: the datagram is lost, as on a wire
            for key, _ in self._sel.select(timeout):
                if key.data == "wake":
                    self._wake_r.recv(64)
                elif key.data is None:
                    self._from_client()
                else:
                    self._from_target(key.fileobj, key.data)

    def _from_client(self) -> None:
        while True:
            try:
                data, client = self._front.recvfrom(65536)
            except BlockingIOError:
                return
            up = self._upstream.get(client)
            if up is None:
                up = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                up.connect(self.target)
                up.setblocking(False)
                self._upstream[client] = up
                self._sel.register(up, selectors.EVENT_READ, client)
            self._schedule("ab", up, data, None)

    def _from_target(self, up: socket.socket, client: tuple[str, int]) -> None:
        while True:
            try:
                data = up.recv(65536)
            except (BlockingIOError, ConnectionRefusedError):
                return
            self._schedule("ba", self._front, data, client)
