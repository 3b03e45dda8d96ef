"""Plays systemd's part for a Type=notify service with TimeoutStartSec and WatchdogSec, so tests (and
later the real stations) can be checked without systemd as PID 1:

    with NotifyHarness([python, "-m", "aerial_station.cli", ...], watchdog_sec=1.0) as h:
        assert h.wait_ready(30)
        ...  # stop the loop somehow
        rc = h.wait_exit(5)   # -SIGABRT if the watchdog fired

It binds a NOTIFY_SOCKET datagram socket, sets WATCHDOG_USEC and WATCHDOG_PID (the pid of the exec'd
process, via a tiny `sh -c exec` trampoline, as systemd sets it to the main pid) and records every
notification. The two supervision phases follow systemd.service(5) and src/core/service.c:

- Start-up (until READY=1) is bounded by `timeout_start_sec` (TimeoutStartSec=; default 30 s, what the
  shipped units in deploy/systemd/ set). If READY=1 has not arrived by then, the process gets SIGTERM
  (systemd's default KillSignal, TimeoutStartFailureMode=terminate), then SIGKILL after `stop_grace_s`
  (TimeoutStopSec=).
- The watchdog (WatchdogSec=) "is activated when the start-up is completed": its clock starts at
  READY=1, not at launch, so a slow start-up is never a watchdog failure. Each WATCHDOG=1 resets it;
  as in systemd, a WATCHDOG=1 (or WATCHDOG_USEC=) received during start-up also arms it early. When no
  ping arrives for `watchdog_sec` the process gets SIGABRT (default WatchdogSignal), then SIGKILL
  after `abort_grace_s` (TimeoutAbortSec=). WATCHDOG=trigger fires it at once, even without WatchdogSec.

Timers are checked every 20 ms (the socket's receive timeout), so an action comes 0-20 ms after its
deadline plus whatever scheduling delay the machine adds.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

TIMEOUT_START_SEC = 30.0  # TimeoutStartSec= of deploy/systemd/teleop-{aerial,master,router}.service


@dataclass
class Notification:
    at: float  # time.monotonic() on receipt
    fields: dict[str, str]


class NotifyHarness:
    def __init__(self, argv: Sequence[str], watchdog_sec: float | None = None,
                 timeout_start_sec: float | None = TIMEOUT_START_SEC, abort_grace_s: float = 2.0,
                 stop_grace_s: float = 2.0, env: dict[str, str] | None = None, **popen_kwargs) -> None:
        self.watchdog_sec = watchdog_sec
        self.timeout_start_sec = timeout_start_sec
        self.abort_grace_s = abort_grace_s
        self.stop_grace_s = stop_grace_s
        self.notifications: list[Notification] = []
        self.ready_at: float | None = None  # READY=1 received: start-up complete
        self.last_ping_at: float | None = None  # watchdog clock; None until armed (READY=1 or a ping)
        self.watchdog_fired_at: float | None = None  # SIGABRT sent
        self.start_timeout_at: float | None = None  # TimeoutStartSec expired: SIGTERM sent
        self.killed_at: float | None = None  # SIGKILL sent (after either of the above)
        self._triggered = False
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._stop = threading.Event()
        self._dir = tempfile.mkdtemp(prefix="otl-notify-")
        self.socket_path = os.path.join(self._dir, "notify.sock")
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(self.socket_path)
        self._sock.settimeout(0.02)
        child_env = dict(os.environ if env is None else env)
        child_env["NOTIFY_SOCKET"] = self.socket_path
        child_env.pop("WATCHDOG_USEC", None)
        if watchdog_sec is not None:
            child_env["WATCHDOG_USEC"] = str(int(watchdog_sec * 1e6))
        trampoline = ["sh", "-c", 'WATCHDOG_PID=$$ exec "$@"', "sh", *argv]
        self.started_at = time.monotonic()
        self.proc = subprocess.Popen(trampoline, env=child_env, **popen_kwargs)
        self._thread = threading.Thread(target=self._run, name="notify-harness", daemon=True)
        self._thread.start()

    # -- queries -------------------------------------------------------------------------------
    def wait_ready(self, timeout: float) -> bool:
        return self._ready.wait(timeout)

    def wait_exit(self, timeout: float) -> int | None:
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def fields(self, key: str) -> list[tuple[float, str]]:
        with self._lock:
            return [(n.at, n.fields[key]) for n in self.notifications if key in n.fields]

    @property
    def pings(self) -> list[float]:
        return [at for at, value in self.fields("WATCHDOG") if value == "1"]

    # -- systemd's side ------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(65536)
                self._record(data)
            except TimeoutError:
                pass
            if self.proc.poll() is not None:
                continue
            now = time.monotonic()
            if self.killed_at is not None:
                continue
            if self.watchdog_fired_at is not None:
                if now - self.watchdog_fired_at > self.abort_grace_s:  # TimeoutAbortSec
                    self._kill(now)
            elif self.start_timeout_at is not None:
                if now - self.start_timeout_at > self.stop_grace_s:  # TimeoutStopSec
                    self._kill(now)
            elif self._watchdog_expired(now):
                self.watchdog_fired_at = now
                self._signal(signal.SIGABRT)
            elif self.ready_at is None and self.timeout_start_sec is not None \
                    and now - self.started_at > self.timeout_start_sec:
                self.start_timeout_at = now
                self._signal(signal.SIGTERM)

    def _watchdog_expired(self, now: float) -> bool:
        if self._triggered:
            return True
        return self.watchdog_sec is not None and self.last_ping_at is not None \
            and now - self.last_ping_at > self.watchdog_sec

    def _record(self, data: bytes) -> None:
        now = time.monotonic()
        lines = data.decode(errors="replace").splitlines()
        fields = dict(line.split("=", 1) for line in lines if "=" in line)
        with self._lock:
            self.notifications.append(Notification(now, fields))
        if "WATCHDOG_USEC" in fields:  # override; systemd re-arms the watchdog from now
            self.watchdog_sec = int(fields["WATCHDOG_USEC"]) * 1e-6 or None
            self.last_ping_at = now
        if fields.get("READY") == "1" and self.ready_at is None:
            self.ready_at = now  # start-up complete: the start timeout ends, the watchdog starts
            self.last_ping_at = now
            self._ready.set()
        if fields.get("WATCHDOG") == "1":
            self.last_ping_at = now
        if fields.get("WATCHDOG") == "trigger":
            self._triggered = True

    def _kill(self, now: float) -> None:
        self.killed_at = now
        self._signal(signal.SIGKILL)

    def _signal(self, sig: int) -> None:
        try:
            self.proc.send_signal(sig)
        except ProcessLookupError:
            pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        self._sock.close()
        shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> NotifyHarness:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
