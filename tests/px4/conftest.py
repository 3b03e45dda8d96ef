"""Fixtures: the PX4 emulator as a separate process on 127.0.0.1, and an independent MAVLink monitor."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Proc:
    """A child process with its stdout captured to a file (no pipe to fill up)."""

    def __init__(self, args: list[str], log: Path):
        self.log = log
        self._fh = open(log, "w")  # noqa: SIM115
        self.p = subprocess.Popen([sys.executable, *args], cwd=ROOT, stdout=self._fh,
                                  stderr=subprocess.STDOUT)

    def text(self) -> str:
        return self.log.read_text()

    def stop(self, sig=signal.SIGTERM) -> None:
        if self.p.poll() is None:
            self.p.send_signal(sig)
            try:
                self.p.wait(5)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        self._fh.close()


@pytest.fixture
def emulator(tmp_path):
    """Factory: start ``python -m sim_backend.px4_emulator`` on a free port; returns (proc, port)."""
    procs = []

    def start(*extra: str):
        port = free_udp_port()
        proc = Proc(["-m", "sim_backend.px4_emulator", "--port", str(port), *extra],
                    tmp_path / f"emulator_{port}.log")
        procs.append(proc)
        deadline = time.monotonic() + 20
        while "listening" not in proc.text():
            assert proc.p.poll() is None, proc.text()
            assert time.monotonic() < deadline, "emulator did not start"
            time.sleep(0.05)
        return proc, port

    yield start
    for p in procs:
        p.stop()


class Monitor:
    """An independent pymavlink GCS (sys 255) watching the emulator: heartbeats, acks, params."""

    def __init__(self, port: int):
        self.c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255,
                                            source_component=190)
        self.c.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                  0, 0, 0)

    def wait(self, kind: str, cond=lambda m: True, timeout: float = 5.0):
        end = time.monotonic() + timeout
        next_hb = 0.0
        while time.monotonic() < end:
            if time.monotonic() > next_hb:
                next_hb = time.monotonic() + 1.0
                self.c.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                          0, 0, 0)
            m = self.c.recv_match(type=kind, blocking=True, timeout=0.1)
            if m is not None and m.get_srcSystem() == 1 and cond(m):
                return m
        return None

    def command(self, cmd: int, *params: float):
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.c.mav.command_long_send(1, 1, cmd, 0, *p)
        return self.wait("COMMAND_ACK", lambda m: m.command == cmd)

    def set_param(self, name: str, value: float, int32: bool = False):
        import struct

        raw = struct.unpack("<f", struct.pack("<i", int(value)))[0] if int32 else float(value)
        ptype = mavutil.mavlink.MAV_PARAM_TYPE_INT32 if int32 else mavutil.mavlink.MAV_PARAM_TYPE_REAL32
        self.c.mav.param_set_send(1, 1, name.encode(), raw, ptype)
        return self.wait("PARAM_VALUE", lambda m: m.param_id == name)

    def close(self):
        self.c.close()


@pytest.fixture
def monitor():
    mons = []

    def make(port: int) -> Monitor:
        mons.append(Monitor(port))
        return mons[-1]

    yield make
    for m in mons:
        m.close()
