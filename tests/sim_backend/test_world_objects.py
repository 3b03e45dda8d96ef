"""Object facts: plug break-away at its threshold, cart pulled against rolling resistance, picking the
box adds its mass, disturbance profiles, scenario files load."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from aerial_station.vehicle import VehicleParams
from sim_backend import SCENARIO_DIR, VehicleSim, VehicleSimConfig, World, WorldConfig, load_world_config
from sim_backend.disturbance import Gusts, ManualPull
from sim_backend.world_config import BoxConfig, CartConfig, GustConfig, HookConfig, PlugConfig, PullConfig
from teleop.lie import exp_so3

VEH = VehicleParams()
I3 = np.eye(3)
Z3 = np.zeros(3)


def drive(world: World, p0: np.ndarray, v: np.ndarray, duration: float, dt: float = 1e-3):
    """Move the body kinematically (no rotation) at constant velocity; yield (t, p, wrench)."""
    for k in range(int(round(duration / dt))):
        p = p0 + v * k * dt
        yield k * dt, p, world.update(k * dt, dt, p, I3, v, Z3)


def test_plug_breaks_away_at_its_threshold():
    hook = HookConfig(stiffness=2000.0, damping=5.0)
    cfg = WorldConfig(hook=hook, plug=PlugConfig(handle_world=(1.4, 0.0, 1.0), break_force=6.0, mass=0.1))
    world = World(cfg, VEH)
    v = np.array([-0.01, 0.0, 0.0])  # back away slowly, hook on the plug
    forces, detached_at = [], None
    for t, _, _ in drive(world, np.array([1.0, 0.0, 1.0]), v, 1.0):
        st = world.state()
        if st.plug_detached:
            detached_at = t
            break
        forces.append(np.linalg.norm(st.hook_force_world))
    assert detached_at is not None and world.state().hooked == "plug"
    # the pull grows by k |v| dt = 0.02 N per step: break within one step of the threshold
    assert max(forces) <= 6.0 and max(forces) > 6.0 - 0.05
    assert world.state().plug_peak_force == pytest.approx(6.0, abs=0.05)
    # stretch at break ~ F / k: 3 mm of travel (plus the damping share)
    assert detached_at == pytest.approx(6.0 / 2000.0 / 0.01, rel=0.1)
    # afterwards the hook only carries the plug's weight
    w = world.update(detached_at + 1e-3, 1e-3, np.array([0.9, 0.0, 1.0]), I3, v, Z3)
    assert w[:3] == pytest.approx([0.0, 0.0, -0.1 * 9.81])


def test_plug_socket_holds_pushes_and_side_loads_and_breaks_on_the_axial_pull():
    hook = HookConfig(stiffness=2000.0, damping=0.0, max_force=100.0)
    plug = PlugConfig(handle_world=(1.4, 0.0, 1.0), break_force=6.0, pull_axis_world=(-2.0, 0.0, 0.0))
    for step, breaks in (((0.01, 0.0, 0.0), False),  # 20 N push into the socket
                         ((0.0, 0.01, 0.0), False),  # 20 N side load
                         ((-0.002, 0.006, 0.0), False),  # 4 N out of the socket (12 N sideways)
                         ((-0.004, 0.006, 0.0), True)):  # 8 N out of the socket
        world = World(WorldConfig(hook=hook, plug=plug), VEH)
        tip_start = np.array([1.0, 0.0, 1.0])  # B1 at the identity: the tip (0.4 m ahead) is on the handle
        world.update(0.0, 1e-3, tip_start, I3, Z3, Z3)
        assert world.state().hooked == "plug"
        world.update(1e-3, 1e-3, tip_start + np.array(step), I3, Z3, Z3)
        st = world.state()
        assert st.plug_detached is breaks, step
        if not breaks:
            # the socket holds: the hook force is the full spring force, whatever its direction
            assert np.linalg.norm(st.hook_force_world) == pytest.approx(2000.0 * np.linalg.norm(step))


def test_cart_pull_force_equals_rolling_resistance_at_steady_speed():
    cart = CartConfig(mass=3.0, rolling_friction=0.08, viscous=1.0, handle_world=(1.4, 0.0, 1.0),
                      travel=(-3.0, 1.0))
    world = World(WorldConfig(cart=cart), VEH)
    v = np.array([-0.2, 0.0, 0.0])
    for _ in drive(world, np.array([1.0, 0.0, 1.0]), v, 4.0):
        pass
    st = world.state()
    assert st.hooked == "cart"
    assert st.cart_velocity == pytest.approx(-0.2, rel=1e-3)
    expected = 0.08 * 3.0 * 9.81 + 1.0 * 0.2  # rolling + viscous [N]
    assert st.hook_force_world[0] == pytest.approx(expected, rel=1e-2)  # pulls the tool tip forward
    assert st.cart_position == pytest.approx(-0.2 * 4.0 + 0.0, abs=0.05)


def test_cart_at_rest_stays_put_below_rolling_resistance():
    world = World(WorldConfig(cart=CartConfig(handle_world=(1.4, 0.0, 1.0))), VEH)
    for _ in drive(world, np.array([1.0, 0.0, 1.0]), Z3, 0.5):
        pass
    world.cart.hooked_force(np.array([1.3995, 0.0, 1.0]), Z3, 1e-3)  # 1.5 N < 0.05 * 4 * 9.81
    assert world.cart.sdot == 0.0


def test_picking_the_box_adds_its_mass():
    vehicle = dataclasses.replace(VEH, tool_tip_body=(0.0, 0.0, -0.3))  # rod under the body
    box = BoxConfig(mass=0.5, center_world=(0.0, 0.0, 1.0 - 0.3 - 0.05 - 0.075))  # handle at the tip
    sim = VehicleSim(vehicle, VehicleSimConfig(), WorldConfig(box=box))
    m = sim.params.mass
    sim.step()
    tr = sim.truth()
    assert tr.world.hooked == "box" and tr.mass == pytest.approx(m + 0.5)
    # hover thrust for m alone: the vehicle + box sinks at g m_box / (m + m_box)
    v0, t0 = sim.truth().v_world, sim.t
    sim.advance_to(0.3)
    a = (sim.truth().v_world - v0) / (sim.t - t0)
    f_thrust = sim.truth().wrench_actuators_body[2]
    apparent_mass = f_thrust / (a[2] + 9.81)
    assert apparent_mass == pytest.approx(m + 0.5, rel=1e-3)
    assert np.linalg.norm(sim.truth().omega_body) < 1e-9  # hanging under the CoM: no torque
    # the world snapshot is taken at the start of the last step (one step, < 1 mm, behind)
    assert sim.truth().world.box_center_world == pytest.approx(sim.truth().p_world + [0, 0, -0.425], abs=1e-3)


def test_box_is_lifted_then_set_down_and_released():
    box = BoxConfig(mass=0.3, center_world=(1.4, 0.0, 0.075), lift_clearance=0.02, release_time=0.2)
    world = World(WorldConfig(box=box, planes=(dataclasses.replace(
        load_world_config(SCENARIO_DIR / "pick_and_place.toml").planes[0]),)), VEH)
    p = np.array([1.0, 0.0, 0.2])  # tool tip on the handle (z = 0.2)
    for _ in drive(world, p, Z3, 0.01):
        pass
    assert world.state().box_state == "attached" and world.payload() is not None
    for _ in drive(world, p, np.array([0.0, 0.0, 0.5]), 0.2):
        pass
    assert world.state().box_state == "lifted"
    for _ in drive(world, p + [0, 0, 0.1], np.array([0.0, 0.0, -0.5]), 0.2):
        pass
    for _ in drive(world, p - [0, 0, 0.001], Z3, 0.4):
        pass
    st = world.state()
    assert st.box_state == "resting" and st.hooked == "" and world.payload() is None


def test_manual_pull_profile_ramps_holds_and_releases():
    pull = ManualPull(PullConfig(direction_world=(0.0, 2.0, 0.0), force=4.0, t_start=1.0, ramp=1.0, hold=2.0))
    assert pull.magnitude(0.5) == 0.0
    assert pull.magnitude(1.5) == pytest.approx(2.0)
    assert pull.magnitude(3.0) == pytest.approx(4.0)
    assert pull.magnitude(4.5) == pytest.approx(2.0)
    assert pull.magnitude(6.0) == 0.0
    assert pull.force_world(3.0) == pytest.approx([0.0, 4.0, 0.0])


def test_gusts_are_seeded_bounded_and_horizontal():
    cfg = GustConfig(rate=1.0, force_max=3.0, seed=9)
    a, b, c = Gusts(cfg), Gusts(cfg), Gusts(dataclasses.replace(cfg, seed=10))
    ts = np.arange(0.0, 30.0, 0.01)
    fa = np.array([a.force_world(t).copy() for t in ts])
    fb = np.array([b.force_world(t).copy() for t in ts])
    fc = np.array([c.force_world(t).copy() for t in ts])
    assert np.array_equal(fa, fb) and not np.array_equal(fa, fc)
    assert np.all(fa[:, 2] == 0.0) and np.abs(fa).max() > 0.5


@pytest.mark.parametrize("path", sorted(SCENARIO_DIR.glob("*.toml")), ids=lambda p: p.stem)
def test_scenario_files_load_and_step(path):
    sim = VehicleSim.from_scenario(path)
    sim.advance_to(0.05)
    assert np.isfinite(sim.truth().p_world).all()


def test_required_scenarios_exist():
    names = {p.stem for p in SCENARIO_DIR.glob("*.toml")}
    assert {"push_and_slide", "cart_pull", "plug_pull", "pick_and_place", "free_flight", "external_pull",
            "ablation_saturation"} <= names


def test_pick_scenario_needs_a_steep_pitch():
    """Tip on the handle: flat or shallow, the rotor guards hit the obstacles; from ~45 deg nothing does."""
    from teleop.lie import rot_y

    cfg = load_world_config(SCENARIO_DIR / "pick_and_place.toml")
    handle = np.array(cfg.box.center_world) + [0.0, 0.0, 0.5 * cfg.box.size[2] + cfg.box.handle_height]
    touching = {}
    for deg in (0.0, 30.0, 38.0, 50.0, 60.0, 90.0):
        world = World(cfg, VEH)
        R = rot_y(np.radians(deg))
        world.update(0.0, 1e-3, handle - R @ np.array(VEH.tool_tip_body), R, Z3, Z3)
        touching[deg] = world.state().in_contact
    assert touching == {0.0: True, 30.0: True, 38.0: True, 50.0: False, 60.0: False, 90.0: False}


def test_hook_engages_without_a_snap_and_slips_above_its_max_force():
    hook = HookConfig(capture_radius=0.04, stiffness=1000.0, damping=0.0, max_force=10.0)
    plug = PlugConfig(handle_world=(1.43, 0.0, 1.0), break_force=50.0)
    world = World(WorldConfig(hook=hook, plug=plug), VEH)
    p = np.array([1.0, 0.0, 1.0])  # tip 3 cm short of the handle: captured
    world.update(0.0, 1e-3, p, I3, Z3, Z3)
    assert world.state().hooked == "plug"
    world.update(1e-3, 1e-3, p, I3, Z3, Z3)
    assert np.linalg.norm(world.state().hook_force_world) < 1e-9
    world.update(2e-3, 1e-3, p - [0.009, 0.0, 0.0], I3, Z3, Z3)  # 9 N < 10 N: still hooked
    assert world.state().hook_force_world == pytest.approx([9.0, 0.0, 0.0])
    world.update(3e-3, 1e-3, p - [0.011, 0.0, 0.0], I3, Z3, Z3)  # 11 N: slips off
    st = world.state()
    assert st.hooked == "" and not st.hook_force_world.any() and not st.plug_detached


def test_broad_phase_never_misses_a_contact():
    cfg = load_world_config(SCENARIO_DIR / "pick_and_place.toml")
    rng = np.random.default_rng(2)
    hits = 0
    for _ in range(300):
        world = World(cfg, VEH)
        p = rng.uniform([1.0, -0.8, -0.2], [3.0, 0.8, 1.2])
        R = exp_so3(rng.normal(size=3))
        world.update(0.0, 1e-3, p, R, Z3, Z3)
        P = p + world.r_body @ R.T
        brute = world.surfaces.forces(P, np.zeros_like(P), world.radii, np.zeros_like(P))
        assert world.state().in_contact == brute
        hits += brute
    assert 30 < hits < 270  # both cases exercised
