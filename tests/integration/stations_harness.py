"""Start both station processes on 127.0.0.1 for a test, watch them, stop them, read their recordings."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from teleop import logtools
from teleop.demo import Monitor, free_port, raise_priority


class StationPair:
    def __init__(self, out: Path, *, operator: str = "push_short", scenario: str = "push_and_slide",
                 vehicle_id: str = "itest", aerial_args: tuple[str, ...] = (), master_args: tuple[str, ...] = ()):
        self.out = out
        self.port = free_port()
        self.ep = f"tcp/127.0.0.1:{self.port}"
        self.vehicle_id = vehicle_id
        env = dict(os.environ, MPLBACKEND="Agg")
        self.aerial = subprocess.Popen(
            [sys.executable, "-m", "aerial_station.cli", "--backend", "sim", "--scenario", scenario,
             "--vehicle-id", vehicle_id, "--listen", self.ep, "--record", str(out / "aerial.mcap"),
             "--duration", "60", *aerial_args],
            stdout=open(out / "aerial.log", "w"), stderr=subprocess.STDOUT, env=env,
            preexec_fn=raise_priority)  # noqa: SIM115
        time.sleep(0.3)
        self.master = subprocess.Popen(
            [sys.executable, "-m", "master_station.cli", "--device", "sim", "--operator", operator,
             "--vehicle-id", vehicle_id, "--connect", self.ep, "--record", str(out / "master.mcap"),
             *master_args],
            stdout=open(out / "master.log", "w"), stderr=subprocess.STDOUT, env=env,
            preexec_fn=raise_priority)  # noqa: SIM115
        self.monitor = Monitor(self.ep, vehicle_id)

    def status(self, role: str):
        with self.monitor._lock:
            return self.monitor.latest.get(f"status/{role}")

    def wait_state(self, role: str, state: str, timeout: float = 30.0) -> float:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            st = self.status(role)
            if st is not None and st.state == state:
                return time.monotonic() - t0
            for p in (self.aerial, self.master):
                if p.poll() is not None:
                    raise AssertionError(f"a station exited early ({p.args[2]}: rc {p.returncode}):\n"
                                         + self.logs())
            time.sleep(0.05)
        raise AssertionError(f"{role} never reached {state}; last status {self.status(role)}\n" + self.logs())

    def logs(self) -> str:
        return "\n".join(f"--- {n}\n{(self.out / n).read_text()[-3000:]}" for n in ("aerial.log", "master.log")
                         if (self.out / n).exists())

    @staticmethod
    def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 15.0) -> int:
        if proc.poll() is None:
            proc.send_signal(sig)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                raise AssertionError(f"{proc.args[2]} did not exit within {timeout} s of signal {sig}") from None
        return proc.returncode

    def close(self) -> None:
        try:
            self.monitor.close()
        finally:
            for p in (self.master, self.aerial):
                if p.poll() is None:
                    p.kill()
                    p.wait()

    def signals(self, station: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Numeric fields of ``<station>/signals`` with t in the stations' monotonic clock [s]."""
        ts, rows = [], []

        def on(ch, msg):
            if ch.topic == f"{station}/signals":
                ts.append(msg.log_time * 1e-9)
                rows.append(logtools.decode(ch, msg.data))

        logtools.scan_log(self.out / f"{station}.mcap", on)
        keys = [k for k, v in rows[-1].items() if not isinstance(v, str | dict)]
        full = [r for r in rows if all(k in r for k in keys)]
        t = np.array([t for t, r in zip(ts, rows, strict=True) if all(k in r for k in keys)])
        return t, {k: np.array([r[k] for r in full], dtype=float) for k in keys}

    def message_times(self, station: str, topic: str) -> np.ndarray:
        """Log times [s] of recorded wire messages on ``topic`` (e.g. aerial/rx/twist)."""
        times: list[float] = []

        def on(ch, msg):
            if ch.topic == topic:
                times.append(msg.log_time * 1e-9)

        logtools.scan_log(self.out / f"{station}.mcap", on)
        return np.array(times)

    def states(self, station: str) -> tuple[np.ndarray, list[str]]:
        """(t, state) per recorded period (states are strings, read from the raw signal records)."""
        ts, states = [], []

        def on(ch, msg):
            if ch.topic == f"{station}/signals":
                d = logtools.decode(ch, msg.data)
                ts.append(msg.log_time * 1e-9)
                states.append(str(d.get("state")))

        logtools.scan_log(self.out / f"{station}.mcap", on)
        return np.array(ts), states
