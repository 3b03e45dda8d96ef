"""Measurements: configured noise, latency, faults, determinism; truth is a separate accessor."""

from __future__ import annotations

import numpy as np
import pytest

from sim_backend import SCENARIO_DIR, SensorConfig, VehicleSim, VehicleSimConfig
from teleop.lie import log_so3
from teleop.protocols import ActuatorCommand


def test_sensor_noise_has_the_configured_standard_deviation():
    sensors = SensorConfig(position_std=0.01, attitude_std=0.02, velocity_std=0.03, gyro_std=0.04)
    sim = VehicleSim(config=VehicleSimConfig(sensors=sensors, seed=5))
    tr = sim.truth()
    reads = [sim.read_state() for _ in range(4000)]
    dp = np.array([r.p_world - tr.p_world for r in reads])
    dv = np.array([r.v_world - tr.v_world for r in reads])
    dR = np.array([log_so3(tr.R_world_body.T @ r.R_world_body) for r in reads])
    dw = np.array([r.omega_body - tr.omega_body for r in reads])
    for err, std in ((dp, 0.01), (dR, 0.02), (dv, 0.03), (dw, 0.04)):
        assert err.std(axis=0) == pytest.approx(np.full(3, std), rel=0.06)
        assert np.all(np.abs(err.mean(axis=0)) < 4 * std / np.sqrt(len(reads)) + 1e-12)


def test_measurement_latency_returns_the_delayed_sample():
    cfg = VehicleSimConfig(sensors=SensorConfig(latency=0.02), start_hovering=False)
    sim = VehicleSim(config=cfg)
    history = {}
    for _ in range(200):
        sim.step()
        history[sim.k] = sim.truth().p_world
    st = sim.read_state()
    assert st.t == pytest.approx(sim.t - 0.02)
    assert np.array_equal(st.p_world, history[sim.k - 20])


def test_same_seed_gives_the_same_trajectory_bit_for_bit():
    def run(seed: int):
        sim = VehicleSim.from_scenario(SCENARIO_DIR / "wind_gusts.toml", sim_overrides=(f"seed={seed}",))
        rng = np.random.default_rng(0)
        out = []
        for _ in range(300):
            st = sim.read_state()
            out.append(np.concatenate([st.p_world, st.R_world_body.ravel(), st.omega_body]))
            sim.write_command(ActuatorCommand(thrust=5.2 + 0.3 * rng.standard_normal(6),
                                              tilt=0.05 * rng.standard_normal(6)))
            sim.advance_to(sim.t + 0.005)
        tr = sim.truth()
        return np.array(out), np.concatenate([tr.p_world, tr.R_world_body.ravel(), tr.v_world])

    a, ta = run(3)
    b, tb = run(3)
    c, _ = run(4)
    assert np.array_equal(a, b) and np.array_equal(ta, tb)
    assert not np.array_equal(a, c)


def test_truth_is_a_copy():
    sim = VehicleSim()
    tr = sim.truth()
    tr.p_world[:] = 99.0
    assert not np.allclose(sim.truth().p_world, 99.0)


def test_nan_state_fault():
    sim = VehicleSim()
    sim.inject_fault("nan_state")
    st = sim.read_state()
    assert np.isnan(st.p_world).all() and np.isnan(st.R_world_body).all()
    sim.clear_fault()
    assert np.isfinite(sim.read_state().p_world).all()


def test_lost_fault_is_unhealthy_ignores_commands_and_holds():
    sim = VehicleSim()
    sim.inject_fault("lost")
    st = sim.read_state()
    assert not st.healthy and st.fault
    sim.write_command(ActuatorCommand(thrust=np.zeros(6), tilt=np.zeros(6)))
    sim.advance_to(2.0)
    tr = sim.truth()
    assert tr.holding and np.linalg.norm(tr.p_world - np.array([0.0, 0.0, 1.0])) < 0.01
    sim.clear_fault()
    assert sim.read_state().healthy


def test_frozen_fault_stops_timestamps():
    sim = VehicleSim()
    sim.inject_fault("frozen")
    t0 = sim.read_state().t
    sim.advance_to(0.5)
    assert sim.read_state().t == t0
    with pytest.raises(ValueError):
        sim.inject_fault("meteor")


def test_close_and_hold_never_raise_and_close_ignores_commands():
    sim = VehicleSim()
    sim.hold()
    sim.close()
    sim.close()
    sim.write_command(ActuatorCommand(thrust=np.zeros(6), tilt=np.zeros(6)))
    assert sim.truth().holding and not sim.read_state().healthy
