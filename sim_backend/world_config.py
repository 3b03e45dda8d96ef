"""Typed description of the interaction world (the ``[world]`` table of a scenario file).

Surfaces (planes, box obstacles) act on the vehicle's contact points: the tool tip and, optionally,
rotor-guard spheres. Objects (cart, plug, box) attach to the tool-tip hook. Disturbances act on the
body. Absent tables mean "no such thing in this world".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from teleop import config as cfg
from teleop.config import doc

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class ContactConfig:
    """Penalty contact and regularised Coulomb friction, shared by all surfaces."""

    stiffness: float = field(default=5000.0, metadata=doc("normal penalty stiffness [N/m]"))
    damping: float = field(default=60.0, metadata=doc("normal penalty damping (compression only) [N s/m]"))
    friction: float = field(default=0.3, metadata=doc("Coulomb friction coefficient mu [-]"))
    slip_velocity: float = field(default=0.005, metadata=doc("friction regularisation velocity [m/s]"))
    friction_damping_max: float = field(
        default=150.0,
        metadata=doc("cap on the stick-phase friction slope mu F_n / v_s (explicit-step stability) [N s/m]"),
    )
    tool_radius: float = field(default=0.01, metadata=doc("radius of the tool-tip contact sphere [m]"))
    rotor_radius: float = field(
        default=0.12, metadata=doc("radius of the guard sphere around each rotor hub and the centre [m]")
    )
    body_contact: bool = field(default=True, metadata=doc("rotor guards and centre also collide"))


@dataclass(frozen=True)
class PlaneConfig:
    """A half-space surface: solid on the side opposite the normal."""

    name: str = field(default="plane", metadata=doc("label in the world state"))
    point_world: Vec3 = field(default=(0.0, 0.0, 0.0), metadata=doc("a point on the plane in W [m]"))
    normal_world: Vec3 = field(default=(0.0, 0.0, 1.0), metadata=doc("outward normal (into free space)"))


@dataclass(frozen=True)
class ObstacleConfig:
    """An axis-aligned solid box (e.g. the tall obstacles around the box to pick)."""

    name: str = field(default="obstacle", metadata=doc("label in the world state"))
    center_world: Vec3 = field(default=(0.0, 0.0, 0.5), metadata=doc("box centre in W [m]"))
    half_extents: Vec3 = field(default=(0.1, 0.5, 0.5), metadata=doc("half sizes along x, y, z [m]"))


@dataclass(frozen=True)
class CartConfig:
    """A cart on a straight rail, pulled by the tool-tip hook at its handle."""

    mass: float = field(default=4.0, metadata=doc("cart mass [kg]"))
    rolling_friction: float = field(default=0.05, metadata=doc("rolling resistance coefficient [-]"))
    viscous: float = field(default=0.5, metadata=doc("viscous drag along the rail [N s/m]"))
    handle_world: Vec3 = field(default=(1.5, 0.0, 1.0), metadata=doc("initial handle position in W [m]"))
    rail_world: Vec3 = field(default=(1.0, 0.0, 0.0), metadata=doc("rail direction in W"))
    travel: tuple[float, float] = field(default=(-1.0, 3.0), metadata=doc("rail end stops [m]"))


@dataclass(frozen=True)
class PlugConfig:
    """A plug held in its socket; breaks away when the hook pulls it out (along ``pull_axis_world``)
    harder than ``break_force``. The socket takes pushes and side loads rigidly."""

    handle_world: Vec3 = field(default=(1.5, 0.0, 1.0), metadata=doc("plug handle position in W [m]"))
    break_force: float = field(default=8.0, metadata=doc("socket holding force threshold [N]"))
    pull_axis_world: Vec3 = field(
        default=(-1.0, 0.0, 0.0),
        metadata=doc("direction out of the socket in W (normalised; default: a socket in a wall facing -x)"),
    )
    mass: float = field(default=0.1, metadata=doc("plug mass, carried after break-away [kg]"))

    def __post_init__(self) -> None:
        if not (self.break_force > 0 and self.mass >= 0 and math.hypot(*self.pull_axis_world) > 0):
            raise ValueError("plug: need break_force > 0, mass >= 0 and a non-zero pull_axis_world")


@dataclass(frozen=True)
class BoxConfig:
    """A box with a handle on top, resting on the floor; the hook picks it up."""

    mass: float = field(default=0.5, metadata=doc("box mass [kg]"))
    size: Vec3 = field(default=(0.15, 0.15, 0.15), metadata=doc("box edge lengths [m]"))
    center_world: Vec3 = field(default=(2.0, 0.0, 0.075), metadata=doc("initial box centre in W [m]"))
    handle_height: float = field(default=0.05, metadata=doc("handle height above the box top [m]"))
    lift_clearance: float = field(default=0.02, metadata=doc("floor clearance that counts as lifted [m]"))
    release_time: float = field(
        default=0.5, metadata=doc("resting time on a surface after a lift that releases the box [s]")
    )


@dataclass(frozen=True)
class HookConfig:
    """The tool-tip hook: captures a handle within a radius, holds it with a spring-damper."""

    capture_radius: float = field(default=0.03, metadata=doc("tip-to-handle capture distance [m]"))
    stiffness: float = field(default=3000.0, metadata=doc("hook spring stiffness [N/m]"))
    damping: float = field(default=40.0, metadata=doc("hook damping [N s/m]"))
    max_force: float = field(default=60.0, metadata=doc("hook slips off above this force [N]"))


@dataclass(frozen=True)
class PullConfig:
    """A manual pull on the body: ramp up, hold, ramp down, along a fixed world direction."""

    direction_world: Vec3 = field(default=(1.0, 0.0, 0.0), metadata=doc("pull direction in W"))
    force: float = field(default=5.0, metadata=doc("peak pull force [N]"))
    point_body: Vec3 = field(default=(0.0, 0.0, 0.0), metadata=doc("application point in B1 [m]"))
    t_start: float = field(default=5.0, metadata=doc("pull start time [s]"))
    ramp: float = field(default=1.0, metadata=doc("ramp-up and ramp-down duration [s]"))
    hold: float = field(default=3.0, metadata=doc("time at peak force [s]"))


@dataclass(frozen=True)
class GustConfig:
    """Seeded wind gusts (raised-cosine force pulses at Poisson times) on a mean wind force."""

    mean_force_world: Vec3 = field(default=(0.0, 0.0, 0.0), metadata=doc("steady wind force in W [N]"))
    rate: float = field(default=0.1, metadata=doc("mean gust rate [1/s]"))
    force_max: float = field(default=3.0, metadata=doc("largest gust peak force [N]"))
    duration: tuple[float, float] = field(default=(0.5, 2.0), metadata=doc("gust duration range [s]"))
    horizontal_only: bool = field(default=True, metadata=doc("gusts in the horizontal plane only"))
    seed: int = field(default=1, metadata=doc("seed of the gust stream"))


@dataclass(frozen=True)
class WorldConfig:
    """Everything the vehicle can touch or be pushed by."""

    contact: ContactConfig = field(default_factory=ContactConfig, metadata=doc("contact model"))
    hook: HookConfig = field(default_factory=HookConfig, metadata=doc("tool-tip hook"))
    planes: tuple[PlaneConfig, ...] = field(default=(), metadata=doc("planar surfaces (floor, walls)"))
    obstacles: tuple[ObstacleConfig, ...] = field(default=(), metadata=doc("solid box obstacles"))
    cart: CartConfig | None = field(default=None, metadata=doc("cart on a rail"))
    plug: PlugConfig | None = field(default=None, metadata=doc("plug in a socket"))
    box: BoxConfig | None = field(default=None, metadata=doc("box to pick and place"))
    pulls: tuple[PullConfig, ...] = field(default=(), metadata=doc("manual pulls on the body"))
    gusts: GustConfig | None = field(default=None, metadata=doc("wind gusts"))


def load_world_config(path: str | Path | None = None, overrides: tuple[str, ...] = ()) -> WorldConfig:
    """The ``[world]`` table of a scenario file (overrides relative to it, e.g. ``plug.break_force=5``)."""
    data = cfg.load_toml(path).get("world", {}) if path is not None else {}
    cfg.apply_overrides(data, overrides)
    return cfg.from_dict(WorldConfig, data, prefix="world")
