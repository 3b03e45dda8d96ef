"""Contact facts: a resting contact balances the push; sliding friction is mu N; obstacles push out."""

from __future__ import annotations

import numpy as np
import pytest

from aerial_station.vehicle import VehicleParams
from sim_backend import VehicleSim, VehicleSimConfig, World, WorldConfig
from sim_backend.contact import SurfaceSet
from sim_backend.world_config import ContactConfig, ObstacleConfig, PlaneConfig, PullConfig

TIP = (0.4, 0.0, 0.0)


def wall_world(x_wall: float, pulls=(), friction=0.3) -> WorldConfig:
    wall = PlaneConfig(name="wall", point_world=(x_wall, 0.0, 0.0), normal_world=(-1.0, 0.0, 0.0))
    return WorldConfig(contact=ContactConfig(friction=friction), planes=(wall,), pulls=tuple(pulls))


def pull(direction, force, point=TIP) -> PullConfig:
    return PullConfig(direction_world=direction, force=force, point_body=point, t_start=0.0, ramp=0.3,
                      hold=1e9)


def test_resting_contact_balances_the_pushing_force():
    world = wall_world(1.0 + 0.4 + 0.011, pulls=[pull((1.0, 0.0, 0.0), 5.0)])
    sim = VehicleSim(config=VehicleSimConfig(p0_world=(1.0, 0.0, 1.0)), world=world)
    sim.advance_to(4.0)
    tr = sim.truth()
    f = tr.world.surface_forces["wall"]
    assert f == pytest.approx([-5.0, 0.0, 0.0], abs=0.02)
    assert np.linalg.norm(tr.v_world) < 1e-3
    assert np.linalg.norm(tr.wrench_ext_body) < 0.02  # push and reaction cancel
    assert tr.world.in_contact


def test_no_contact_force_when_away_from_the_wall():
    sim = VehicleSim(world=wall_world(2.0))
    sim.advance_to(0.5)
    tr = sim.truth()
    assert not tr.world.in_contact and not tr.world.contact_force_world.any()


def sled(pull_x: float, mu: float = 0.3) -> VehicleSim:
    """Rotors off, the vehicle rests on its guard spheres on the floor, pulled along +x at the centre."""
    world = WorldConfig(contact=ContactConfig(friction=mu), planes=(PlaneConfig(name="floor"),),
                        pulls=(pull((1.0, 0.0, 0.0), pull_x, point=(0.0, 0.0, 0.0)),))
    cfg = VehicleSimConfig(start_hovering=False, p0_world=(0.0, 0.0, 0.119))
    return VehicleSim(config=cfg, world=world)


def test_resting_on_the_floor_carries_the_weight():
    sim = sled(0.0)
    sim.advance_to(2.0)
    tr = sim.truth()
    assert tr.world.surface_forces["floor"] == pytest.approx([0.0, 0.0, sim.params.mass * 9.81], rel=1e-3)
    assert np.linalg.norm(tr.v_world) < 1e-4


def test_sliding_friction_is_mu_times_normal_force():
    mu = 0.3
    sim = sled(15.0, mu)  # 15 N > mu m g = 9.4 N: slides
    sim.advance_to(1.5)
    tr = sim.truth()
    f = tr.world.surface_forces["floor"]
    N = sim.params.mass * 9.81
    assert tr.v_world[0] > 0.5
    assert f[2] == pytest.approx(N, rel=1e-3)
    assert f[0] == pytest.approx(-mu * N, rel=1e-3)  # opposes the slip
    assert sim.body.a[0] == pytest.approx((15.0 - mu * N) / sim.params.mass, rel=1e-2)


def test_sticking_friction_holds_below_mu_n():
    sim = sled(5.0)  # 5 N < mu m g = 9.4 N
    sim.advance_to(2.0)
    tr = sim.truth()
    assert tr.world.surface_forces["floor"][0] == pytest.approx(-5.0, rel=1e-3)
    assert abs(tr.v_world[0]) < 0.01  # regularised Coulomb: slow creep only


def test_penalty_contact_is_compression_only():
    s = SurfaceSet(ContactConfig(), (PlaneConfig(),), ())
    P = np.array([[0.0, 0.0, -0.001]])
    F = np.zeros((1, 3))
    assert s.forces(P, np.array([[0.0, 0.0, 10.0]]), np.zeros(1), F)  # leaving fast: no pull
    assert np.all(F == 0.0)
    s.forces(P, np.zeros((1, 3)), np.zeros(1), F)
    assert F[0] == pytest.approx([0.0, 0.0, 5.0])  # k delta


def test_obstacle_pushes_a_point_out_through_the_nearest_face():
    box = ObstacleConfig(center_world=(0.0, 0.0, 0.5), half_extents=(0.1, 0.5, 0.5))
    s = SurfaceSet(ContactConfig(stiffness=1000.0), (), (box,))
    F = np.zeros((2, 3))
    P = np.array([[0.09, 0.0, 0.5], [-0.15, 0.0, 0.5]])
    s.forces(P, np.zeros((2, 3)), np.array([0.0, 0.1]), F)
    assert F[0] == pytest.approx([1000.0 * 0.01, 0.0, 0.0])  # inside, nearest face +x
    assert F[1] == pytest.approx([-1000.0 * 0.05, 0.0, 0.0])  # sphere overlapping the -x face


def test_world_wrench_torque_is_r_cross_f():
    cfg = WorldConfig(contact=ContactConfig(body_contact=False), planes=(PlaneConfig(),))
    world = World(cfg, VehicleParams())
    # tool tip sphere (radius 0.01) 5 mm into the floor
    w = world.update(0.0, 1e-3, np.array([-0.4, 0.0, 0.005]), np.eye(3), np.zeros(3), np.zeros(3))
    fz = 5000.0 * 0.005
    assert w == pytest.approx([0.0, 0.0, fz, 0.0, -0.4 * fz, 0.0])
