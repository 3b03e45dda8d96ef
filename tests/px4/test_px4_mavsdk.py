"""Conformance with an independent PX4-oriented client: MAVSDK talks to the emulator.

The ``mavsdk`` wheel installed here is 4.x: the native binding, which loads ``libcmavsdk.so`` in
process. It does not ship (or need) the ``mavsdk_server`` binary of the older gRPC wrapper
(now ``mavsdk-grpc``). Skipped with the reason if the library cannot be loaded.
"""

from __future__ import annotations

import math
import time

import pytest

pytestmark = pytest.mark.integration

try:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Attitude, Offboard
    from mavsdk.plugins.telemetry import FlightMode, Telemetry
except Exception as exc:  # noqa: BLE001 - ImportError or the native library failing to load
    pytest.skip(f"MAVSDK not usable here: {exc!r}", allow_module_level=True)


def poll(fn, timeout=5.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = fn()
        if v:
            return v
        time.sleep(0.1)
    return fn()


def retry(call, timeout=10.0):
    """``call()``, repeated every 0.2 s while it raises (e.g. a refused offboard start), until ``timeout``."""
    end = time.monotonic() + timeout
    while True:
        try:
            return call()
        except Exception:
            if time.monotonic() > end:
                raise
            time.sleep(0.2)


def test_mavsdk_sees_telemetry_arms_and_starts_offboard(emulator):
    emu, port = emulator()
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        assert int(sdk.add_any_connection(f"udpout://127.0.0.1:{port}")) == 0  # SUCCESS
        system = sdk.first_autopilot(10.0)
        assert system is not None, "MAVSDK did not discover the emulator as an autopilot"
        tel, act, off = Telemetry(system), Action(system), Offboard(system)

        # telemetry: position (GLOBAL_POSITION_INT / LOCAL_POSITION_NED), attitude, armed, flight mode
        assert poll(lambda: math.isfinite(tel.attitude_quaternion().w))
        q = tel.attitude_quaternion()
        assert abs(q.w - 1.0) < 1e-3  # level on the ground
        assert poll(lambda: math.isfinite(tel.position().latitude_deg)
                    and math.isfinite(tel.position_velocity_ned().position.down_m))  # streams arrive separately
        pos = tel.position()
        assert abs(pos.latitude_deg - 47.397742) < 1e-5 and abs(pos.relative_altitude_m) < 0.05
        assert abs(tel.position_velocity_ned().position.down_m) < 0.05
        assert tel.armed() is False
        assert tel.flight_mode() == FlightMode.POSCTL

        # offboard: a setpoint first (MAVSDK then streams it at 20 Hz), then start, then arm
        off.set_attitude(Attitude(0.0, 0.0, 0.0, 0.6))
        time.sleep(1.3)  # the emulator, like PX4, wants the stream for > 1 s
        retry(off.start)  # (> 1 s of *its* clock, which skips time the machine stalled it: retry a refusal)
        assert poll(lambda: tel.flight_mode() == FlightMode.OFFBOARD)
        act.arm()
        assert poll(lambda: tel.armed())
        assert poll(lambda: tel.position().relative_altitude_m > 0.3, 5)  # 0.6 of max thrust climbs
        off.stop()  # MAVSDK switches to Hold
        assert poll(lambda: tel.flight_mode() == FlightMode.HOLD)
    finally:
        sdk.destroy()
    assert "armed (arm command)" in emu.text() and "mode OFFBOARD (commanded)" in emu.text()
