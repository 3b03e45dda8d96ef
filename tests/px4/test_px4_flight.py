"""Backend against the emulator, as separate processes over UDP on 127.0.0.1.

connect -> stream -> OFFBOARD -> arm -> climb and hover at 1 m -> disengage (AUTO.LOITER); then a
second flight whose backend process is killed with SIGKILL: the emulator's offboard-loss failsafe
(COM_OF_LOSS_T set to 0.5 s over the PARAM protocol, COM_OBL_RC_ACT = 0 -> POSCTL) takes over.
"""

from __future__ import annotations

import json
import signal
import time

import pytest

from aerial_station.backends import px4_mapping as mp

from .conftest import Proc

pytestmark = pytest.mark.integration


def lines(proc: Proc) -> list[dict]:
    out = []
    for line in proc.text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return out


def wait_for(pred, timeout: float, proc: Proc | None = None):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        if proc is not None and proc.p.poll() is not None:
            break
        time.sleep(0.1)
    return pred()


def hovering(proc: Proc, seconds: float = 1.0):
    """True once the last ``seconds`` of state lines are all armed, OFFBOARD and within 0.1 m of 1 m."""
    st = [x for x in lines(proc) if "z" in x]
    if not st:
        return False
    recent = [x for x in st if x["t"] > st[-1]["t"] - seconds]
    return (st[-1]["t"] - recent[0]["t"] >= seconds - 0.15
            and all(x["armed"] and x["mode"] == "OFFBOARD" and abs(x["z"] - 1.0) < 0.1 for x in recent))


def test_engage_hover_disengage(emulator, tmp_path):
    emu, port = emulator()
    # mode changes are confirmed by the 1 Hz HEARTBEAT, so OFFBOARD, arming and LOITER each take up to a second:
    # the run lasts long enough for >= 2 heartbeats and many state lines after the disengage (at 12 s, one
    # run on a loaded CI host confirmed LOITER 0.06 s before the end, after the last state line)
    run = Proc(["tests/px4/backend_runner.py", "--url", f"udpout:127.0.0.1:{port}", "--disengage-after", "7",
                "--duration", "15"], tmp_path / "runner.log")
    try:
        assert wait_for(lambda: hovering(run, 1.0), 25, run), run.text()[-3000:]
        run.p.wait(30)
    finally:
        run.stop()
    ev = [(x["event"], x["text"]) for x in lines(run) if "event" in x]
    kinds = [k for k, _ in ev]
    assert ("confirmed", "mode OFFBOARD confirmed by HEARTBEAT") in ev
    assert ("confirmed", "arm confirmed by HEARTBEAT") in ev
    assert kinds.index("engage") < kinds.index("armed") < kinds.index("disengage")
    assert ("confirmed", "mode AUTO.LOITER confirmed by HEARTBEAT") in ev
    st = [x for x in lines(run) if "z" in x]
    assert all(x["healthy"] for x in st if x["t"] > 1.0)
    assert st[-1]["mode"] == "AUTO.LOITER" and abs(st[-1]["z"] - 1.0) < 0.15  # the autopilot holds
    assert any(x["offset"] is not None for x in st)  # TIMESYNC converged
    assert "mode AUTO.LOITER (commanded)" in emu.text()


def test_kill_backend_triggers_offboard_loss_failsafe(emulator, monitor, tmp_path):
    emu, port = emulator()
    mon = monitor(port)
    ack = mon.set_param("COM_OF_LOSS_T", 0.5)
    assert ack is not None and abs(ack.param_value - 0.5) < 1e-6
    ack = mon.set_param("COM_OBL_RC_ACT", 0, int32=True)
    assert ack is not None
    run = Proc(["tests/px4/backend_runner.py", "--url", f"udpout:127.0.0.1:{port}", "--duration", "60"],
               tmp_path / "runner.log")
    try:
        assert wait_for(lambda: hovering(run, 1.0), 25, run), run.text()[-3000:]
        hb = mon.wait("HEARTBEAT", lambda m: mp.decode_custom_mode(m.custom_mode)[0] == mp.MAIN_OFFBOARD)
        assert hb is not None and mp.is_armed(hb.base_mode)
        run.p.send_signal(signal.SIGKILL)
        run.p.wait(5)
        t_kill = time.monotonic()
        hb = mon.wait("HEARTBEAT", lambda m: mp.decode_custom_mode(m.custom_mode)[0] != mp.MAIN_OFFBOARD,
                      timeout=10)
        t_switch = time.monotonic()
    finally:
        run.stop()
    assert hb is not None, emu.text()
    assert mp.decode_custom_mode(hb.custom_mode) == (mp.MAIN_POSCTL, 0)
    assert mp.is_armed(hb.base_mode)  # position hold, still flying
    assert t_switch - t_kill >= 0.4  # not before COM_OF_LOSS_T (0.5 s; heartbeat at 1 Hz adds up to 1 s)
    assert "offboard loss failsafe" in emu.text()
    pos = mon.wait("LOCAL_POSITION_NED", timeout=3)
    assert pos is not None and abs(-pos.z - 1.0) < 0.2  # still near 1 m under the failsafe hold
