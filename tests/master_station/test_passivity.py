"""Time-domain passivity observer/controller (master_station/passivity.py) on synthetic ports.

The port moves sinusoidally (v = A w cos(w t)); the "network" returns a wrench. Sign convention:
P = -w . v is power into the network, E = sum P dt (passive iff E >= 0).
"""

from __future__ import annotations

import numpy as np
import pytest

from master_station.passivity import PassivityController, PassivityParams

DT = 0.001
A, W = 0.02, 2 * np.pi * 2.0  # 2 cm at 2 Hz


def _motion(n):
    t = np.arange(n) * DT
    x = A * np.sin(W * t)
    v = A * W * np.cos(W * t)
    return t, x, v


def _run(network, enabled, n=4000, gain=1.0):
    """network(k, x, v) -> force along x; returns the energy trace and the applied forces."""
    pc = PassivityController(PassivityParams(enabled=enabled, alpha_max_t=1e4), DT)
    _, x, v = _motion(n)
    E, applied = np.zeros(n), np.zeros(n)
    w, vel = np.zeros(6), np.zeros(6)
    for k in range(n):
        w[0] = network(k, x, v)
        vel[0] = v[k]
        out = pc.damp(w, vel, gain)
        f_app = gain * out  # what the admittance receives (the intake's gain)
        pc.observe(f_app, vel)
        E[k] = pc.energy[0]
        applied[k] = f_app[0]
    return E, applied, pc


def test_a_spring_is_lossless_and_a_damper_absorbs():
    k_s, b = 200.0, 5.0
    E_spring, _, _ = _run(lambda k, x, v: -k_s * x[k], enabled=False)
    E_damper, _, _ = _run(lambda k, x, v: -b * v[k], enabled=False)
    stored_max = 0.5 * k_s * A**2  # 0.04 J
    assert np.abs(E_spring).max() <= stored_max * 1.05  # stores and returns, bounded by 1/2 k A^2
    assert abs(E_spring[-1]) <= 0.01 * stored_max * 10  # whole cycles: back to ~0 (explicit sampling)
    expected = b * (A * W) ** 2 / 2 * 4000 * DT  # mean b v^2 over 4 s
    assert E_damper[-1] == pytest.approx(expected, rel=0.01)
    assert E_damper.min() >= 0.0


def test_a_delayed_spring_generates_energy_that_the_controller_dissipates():
    k_s, lag = 200.0, 100  # 100 ms round trip
    delayed = lambda k, x, v: -k_s * x[max(k - lag, 0)]
    E_off, _, _ = _run(delayed, enabled=False)
    E_on, f_on, pc = _run(delayed, enabled=True)
    assert E_off[-1] < -0.5  # active: the network generated > 0.5 J over 8 cycles
    assert E_on.min() >= -1e-9  # with the PC: never below zero (float rounding only)
    assert pc.dissipated[0] == pytest.approx(-E_off[-1], rel=0.05)  # dissipated what the network made
    assert np.isfinite(f_on).all()


def test_no_damping_while_passive_and_below_v_min():
    pc = PassivityController(PassivityParams(enabled=True), DT)
    w, v = np.zeros(6), np.zeros(6)
    w[0], v[0] = -1.0, 0.1  # resisting the motion: absorbing
    assert np.array_equal(pc.damp(w, v), w) and pc.alpha[0] == 0.0
    pc.energy[0] = -0.01
    v[0] = 1e-5  # too slow to dissipate anything with a bounded damper
    assert np.array_equal(pc.damp(w, v), w) and pc.alpha[0] == 0.0


def test_alpha_dissipates_exactly_the_deficit_and_is_capped():
    pc = PassivityController(PassivityParams(enabled=True, alpha_max_t=1e6), DT)
    w, v = np.zeros(6), np.zeros(6)
    w[0], v[0] = 0.5, 0.1  # pushing along the motion: generating 0.05 W
    pc.energy[0] = -1e-4
    out = pc.damp(w, v).copy()
    pc.observe(out, v)
    assert pc.energy[0] == pytest.approx(0.0, abs=1e-15)
    capped = PassivityController(PassivityParams(enabled=True, alpha_max_t=2.0), DT)
    capped.energy[0] = -1.0
    capped.damp(w, v)
    assert capped.alpha[0] == 2.0


def test_gain_on_the_way_to_the_admittance_is_accounted_for():
    delayed = lambda k, x, v: -200.0 * x[max(k - 100, 0)]
    E_on, _, _ = _run(delayed, enabled=True, gain=4.0)
    assert E_on.min() >= -1e-9


def test_observer_alone_never_changes_the_wrench_and_open_port_resets():
    pc = PassivityController(PassivityParams(enabled=False), DT)
    w, v = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0]), np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    for _ in range(10):
        assert np.array_equal(pc.damp(w, v), w)
        pc.observe(w, v)
    assert pc.energy[0] == pytest.approx(-10 * 0.03 * DT)
    pc.observe(None, v)
    assert pc.energy[0] == 0.0


def test_rotation_port_is_observed_separately():
    pc = PassivityController(PassivityParams(enabled=True), DT)
    w = np.array([0.0, 0.0, 0.0, 0.2, 0.0, 0.0])
    v = np.array([0.1, 0.0, 0.0, 0.5, 0.0, 0.0])
    out = pc.damp(w, v).copy()
    pc.observe(out, v)
    assert pc.energy[0] == 0.0 and pc.energy[1] >= -1e-15
    assert out[0] == 0.0  # the rotational deficit is not taken out of the translational port
