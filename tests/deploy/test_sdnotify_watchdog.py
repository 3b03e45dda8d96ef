"""teleop.sdnotify against a socket, and a dummy control loop under the systemd-like notify harness.

Tolerance: the harness polls every 20 ms and the machine is shared, so the watchdog kill must come
no earlier than WatchdogSec after the last ping (the start-up SIGTERM no earlier than TimeoutStartSec
after launch) and no later than 0.5 s after that. The watchdog clock starts at READY=1, as systemd's
does, so how long the start-up takes on a loaded machine does not matter (up to TimeoutStartSec).
"""

from __future__ import annotations

import os
import signal
import socket
import sys
import time
from pathlib import Path

import pytest
from sd_notify_harness import NotifyHarness

from teleop.sdnotify import SdNotifier, WatchdogPacer, watchdog_usec_from_env

LOOP = [sys.executable, str(Path(__file__).with_name("dummy_control_loop.py"))]
WATCHDOG_SEC = 1.0
START_LIMIT_S = 1.0  # TimeoutStartSec for the start-up test (the shipped units use 30 s)
KILL_TOLERANCE_S = 0.5


def test_notifier_is_a_no_op_without_notify_socket():
    n = SdNotifier.from_env({})
    assert not n.enabled
    assert n.ready() is False and n.watchdog() is False and n.failures == 0
    assert n.watchdog_interval() is None
    assert WatchdogPacer(n).tick(0.0) is False


def test_notifier_sends_datagrams(tmp_path):
    path = str(tmp_path / "n.sock")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
        server.bind(path)
        n = SdNotifier.from_env({"NOTIFY_SOCKET": path})
        assert n.ready("disengaged") and n.watchdog() and n.stopping()
        got = [server.recv(4096).decode() for _ in range(3)]
        n.close()
    assert got == ["READY=1\nSTATUS=disengaged", "WATCHDOG=1", "STOPPING=1"]


def test_abstract_socket_and_unreachable_socket_never_raise():
    name = f"otl-notify-{os.getpid()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
        server.bind(b"\0" + name.encode())
        n = SdNotifier.from_env({"NOTIFY_SOCKET": "@" + name})
        assert n.watchdog() and server.recv(64) == b"WATCHDOG=1"
    gone = SdNotifier.from_env({"NOTIFY_SOCKET": "/nonexistent/notify.sock"})
    assert gone.ready() is False and gone.failures == 1


def test_watchdog_interval_is_half_of_watchdog_usec_and_respects_watchdog_pid():
    env = {"NOTIFY_SOCKET": "/x", "WATCHDOG_USEC": "1000000"}
    assert SdNotifier.from_env(env).watchdog_interval() == pytest.approx(0.5)
    assert watchdog_usec_from_env({**env, "WATCHDOG_PID": str(os.getpid())}) == 1_000_000
    assert watchdog_usec_from_env({**env, "WATCHDOG_PID": "1"}) is None  # meant for another process
    assert watchdog_usec_from_env({"WATCHDOG_USEC": "0"}) is None
    assert watchdog_usec_from_env({"WATCHDOG_USEC": "junk"}) is None


def test_pacer_pings_at_most_once_per_interval():
    sent = []
    n = SdNotifier(address="/x", watchdog_usec=200_000)
    n.notify = lambda *fields: sent.append(fields) or True  # type: ignore[method-assign]
    pacer = WatchdogPacer(n)
    pings = sum(pacer.tick(k * 0.005) for k in range(200))  # 1 s of a 200 Hz loop, interval 0.1 s
    assert pings == 10


def test_hung_control_loop_is_killed_within_watchdog_sec():
    with NotifyHarness([*LOOP, "--run-s", "1.0", "--then", "hang"], watchdog_sec=WATCHDOG_SEC) as h:
        assert h.wait_ready(20), "dummy loop never sent READY=1"
        rc = h.wait_exit(20)
        pings = h.pings
    assert rc == -signal.SIGABRT
    assert len(pings) >= 2  # the live loop pinged every WatchdogSec/2
    assert max(b - a for a, b in zip(pings, pings[1:], strict=False)) < WATCHDOG_SEC
    silence = h.watchdog_fired_at - pings[-1]
    print(f"watchdog fired {silence:.3f} s after the last ping (WatchdogSec={WATCHDOG_SEC})")
    assert WATCHDOG_SEC <= silence <= WATCHDOG_SEC + KILL_TOLERANCE_S, silence
    assert h.fields("STATUS")[-1][1] == "hung"


def test_loop_ignoring_sigabrt_gets_sigkill_after_the_grace():
    with NotifyHarness([*LOOP, "--run-s", "0.3", "--then", "ignore-abort-hang"], watchdog_sec=0.5,
                       abort_grace_s=0.5) as h:
        assert h.wait_ready(20)
        rc = h.wait_exit(20)
    assert rc == -signal.SIGKILL
    assert h.killed_at - h.watchdog_fired_at >= 0.5


def test_clean_exit_sends_stopping_and_is_not_killed():
    with NotifyHarness([*LOOP, "--run-s", "0.5", "--then", "exit"], watchdog_sec=WATCHDOG_SEC) as h:
        assert h.wait_ready(20)
        rc = h.wait_exit(20)
        time.sleep(0.05)
    assert rc == 0 and h.watchdog_fired_at is None
    assert h.fields("STOPPING") and h.fields("STOPPING")[0][1] == "1"


def test_slow_start_up_is_not_a_watchdog_failure_but_a_hang_after_ready_is():
    # silent for 3 x WatchdogSec before READY=1: systemd's watchdog only starts at READY=1
    with NotifyHarness([*LOOP, "--ready-after-s", "1.5", "--run-s", "0.5", "--then", "hang"],
                       watchdog_sec=0.5) as h:
        assert h.wait_ready(20), "dummy loop never sent READY=1"
        rc = h.wait_exit(20)
        pings = h.pings
    assert h.ready_at - h.started_at >= 1.5 > h.watchdog_sec
    assert rc == -signal.SIGABRT and h.start_timeout_at is None
    assert h.watchdog_fired_at > h.ready_at + 0.5  # not before the loop had run and hung
    silence = h.watchdog_fired_at - pings[-1]
    print(f"READY after {h.ready_at - h.started_at:.3f} s (WatchdogSec=0.5), watchdog fired {silence:.3f} s "
          "after the last ping")
    assert 0.5 <= silence <= 0.5 + KILL_TOLERANCE_S, silence


def test_a_process_that_never_becomes_ready_is_stopped_by_the_start_up_limit():
    # it pings the watchdog all along (that arms the watchdog, as in systemd) but never sends READY=1:
    # pings are no substitute for READY, TimeoutStartSec ends it with SIGTERM
    with NotifyHarness([*LOOP, "--run-s", "60", "--then", "exit", "--no-ready"], watchdog_sec=WATCHDOG_SEC,
                       timeout_start_sec=START_LIMIT_S) as h:
        rc = h.wait_exit(20)
    assert not h.fields("READY") and h.ready_at is None
    assert len(h.pings) >= 2
    assert rc == -signal.SIGTERM and h.watchdog_fired_at is None and h.killed_at is None
    waited = h.start_timeout_at - h.started_at
    print(f"start-up limit: SIGTERM {waited:.3f} s after launch (TimeoutStartSec={START_LIMIT_S})")
    assert START_LIMIT_S <= waited <= START_LIMIT_S + KILL_TOLERANCE_S, waited
