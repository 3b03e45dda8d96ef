"""Actuator limits: thrust within [T_min, T_max] and tilt rate within its limit whatever is commanded."""

from __future__ import annotations

import numpy as np
import pytest

from sim_backend import VehicleSim
from teleop.protocols import ActuatorCommand


def random_command(rng: np.random.Generator) -> ActuatorCommand:
    scale = 10.0 ** rng.uniform(-1, 8)
    T = rng.normal(0.0, scale, 6)
    tilt = rng.normal(0.0, scale, 6)
    for arr in (T, tilt):
        bad = rng.random(6) < 0.15
        arr[bad] = rng.choice([np.nan, np.inf, -np.inf], bad.sum())
    return ActuatorCommand(thrust=T, tilt=tilt)


def test_thrust_and_tilt_stay_within_limits_for_any_setpoint():
    sim = VehicleSim()
    p = sim.params
    rng = np.random.default_rng(3)
    lim = p.tilt_rate_max * sim.dt * (1 + 1e-12)
    for _ in range(300):
        sim.write_command(random_command(rng))
        for _ in range(3):
            tilt_before = sim.actuators.tilt.copy()
            sim.step()
            st = sim.read_state()
            assert np.all(np.isfinite(st.thrust)) and np.all(np.isfinite(st.tilt))
            assert np.all(st.thrust >= p.T_min) and np.all(st.thrust <= p.T_max)
            assert np.all(np.abs(st.tilt - tilt_before) <= lim)
            tr = sim.truth()
            assert np.all(np.isfinite(tr.p_world)) and np.all(tr.thrust <= p.T_max)


def test_clipping_is_reported():
    sim = VehicleSim()
    n0 = sim.clip_stats.thrust_clipped
    sim.write_command(ActuatorCommand(thrust=np.array([50.0, 1, 1, 1, 1, -3.0]), tilt=np.zeros(6)))
    s = sim.clip_stats
    assert s.thrust_clipped == n0 + 1 and s.last_thrust_clipped
    assert s.last_clipped_mask == (True, False, False, False, False, True)
    assert sim.actuators.thrust_sp[0] == sim.params.T_max and sim.actuators.thrust_sp[5] == 0.0
    sim.write_command(ActuatorCommand(thrust=np.ones(6), tilt=np.zeros(6)))
    assert not sim.clip_stats.last_thrust_clipped and sim.clip_stats.thrust_clipped == n0 + 1


def test_nan_setpoint_keeps_the_last_finite_setpoint():
    sim = VehicleSim()
    good = ActuatorCommand(thrust=np.full(6, 5.0), tilt=np.full(6, 0.1))
    sim.write_command(good)
    sim.write_command(ActuatorCommand(thrust=np.array([np.nan, 6, 6, 6, 6, 6.0]), tilt=np.full(6, np.inf)))
    assert sim.clip_stats.last_nonfinite and sim.clip_stats.nonfinite == 1
    assert sim.actuators.thrust_sp == pytest.approx([5.0, 6, 6, 6, 6, 6])
    assert sim.actuators.tilt_sp == pytest.approx(np.full(6, 0.1))


def test_rotor_follows_a_first_order_lag():
    sim = VehicleSim()
    p = sim.params
    T0 = sim.actuators.thrust.copy()
    sim.write_command(ActuatorCommand(thrust=np.full(6, 8.0), tilt=np.zeros(6)))
    sim.advance_to(p.rotor_time_constant)
    frac = (sim.actuators.thrust - T0) / (8.0 - T0)
    assert frac == pytest.approx(np.full(6, 1 - np.exp(-1)), rel=1e-6)


def test_tilt_servo_is_rate_limited_on_large_steps():
    sim = VehicleSim()
    sim.write_command(ActuatorCommand(thrust=sim.actuators.thrust.copy(), tilt=np.full(6, 1.5)))
    sim.advance_to(0.1)
    # a 1.5 rad step takes at least 0.25 s at 6 rad/s
    assert sim.actuators.tilt == pytest.approx(np.full(6, 0.6), rel=1e-9)


def test_malformed_command_is_rejected_not_raised():
    sim = VehicleSim()
    sp = sim.actuators.thrust_sp.copy()
    sim.write_command(ActuatorCommand(thrust=np.ones(5), tilt=np.zeros(6)))
    sim.write_command(ActuatorCommand(thrust=None, tilt="x"))  # type: ignore[arg-type]
    assert sim.clip_stats.nonfinite == 2
    assert np.array_equal(sim.actuators.thrust_sp, sp)
