"""The interaction world: surfaces, hooked objects and disturbances acting on the vehicle.

Each physics step, :meth:`World.update` takes the true body state and returns the external body
wrench ``[f_B1; tau_B1]`` about the B1 origin. Contact points (B1): the tool tip and, with
``contact.body_contact``, guard spheres at the centre and the rotor hubs; while a box is carried,
its bottom too. A hooked box is a rigid payload (``payload()`` / ``payload_version``), applied by the
vehicle sim to the body inertia. :meth:`World.state` reports interaction forces and object states
for metrics only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from aerial_station.vehicle import VehicleParams, rotor_geometry
from sim_backend.contact import SurfaceSet
from sim_backend.disturbance import Gusts, ManualPull
from sim_backend.objects import Box, Cart, Plug
from sim_backend.world_config import WorldConfig

_sum, _any = np.add.reduce, np.logical_or.reduce


@dataclass
class WorldState:
    """Snapshot for metrics and plots (never for control). Forces act ON the vehicle, in W [N]."""

    t: float = 0.0
    in_contact: bool = False  # any surface touches the vehicle (or the carried box)
    contact_force_world: np.ndarray = field(default_factory=lambda: np.zeros(3))  # all surfaces
    tool_contact_force_world: np.ndarray = field(default_factory=lambda: np.zeros(3))  # at the tip
    surface_forces: dict[str, np.ndarray] = field(default_factory=dict)  # per surface name
    hooked: str = ""  # "cart" | "plug" | "box" | ""
    hook_force_world: np.ndarray = field(default_factory=lambda: np.zeros(3))  # at the tip
    cart_position: float = float("nan")  # along the rail from the start [m]
    cart_velocity: float = float("nan")
    cart_handle_world: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    plug_detached: bool = False
    plug_peak_force: float = 0.0
    plug_detach_time: float = float("nan")
    box_state: str = ""  # "resting" | "attached" | "lifted"
    box_center_world: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    pull_force_world: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gust_force_world: np.ndarray = field(default_factory=lambda: np.zeros(3))
    wrench_body: np.ndarray = field(default_factory=lambda: np.zeros(6))  # total external wrench, B1


class World:
    """Stateful world stepped by the vehicle sim at the physics rate."""

    def __init__(self, config: WorldConfig, vehicle: VehicleParams):
        self.config = config
        c = config.contact
        self.surfaces = SurfaceSet(c, config.planes, config.obstacles)
        pts = [np.asarray(vehicle.tool_tip_body, float)]
        radii = [c.tool_radius]
        if c.body_contact:
            pts += [np.zeros(3), *rotor_geometry(vehicle).r]
            radii += [c.rotor_radius] * (1 + vehicle.n_rotors)
        self.r_body = np.array(pts)
        self.radii = np.array(radii)
        n = len(pts)
        extent = float(np.max(np.linalg.norm(self.r_body, axis=1) + self.radii))
        self._bound = extent + 0.05  # broad-phase radius about the B1 origin [m]
        self._handle_bound = float(np.linalg.norm(self.r_body[0])) + 2.0 * config.hook.capture_radius + 0.05
        self._P = np.zeros((n, 3))
        self._V = np.zeros((n, 3))
        self._F = np.zeros((n, 3))
        self._Fb = np.zeros((n, 3))
        self._W = np.zeros((3, 3))
        self._W_flat = self._W.reshape(9)  # a view, for the one-write hat()
        self._bx = (np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1), np.zeros((1, 3)))
        self.cart = Cart(config.cart, config.hook) if config.cart else None
        self.plug = Plug(config.plug, config.hook) if config.plug else None
        self.box = Box(config.box) if config.box else None
        self.pulls = [ManualPull(c) for c in config.pulls]
        self.gusts = Gusts(config.gusts) if config.gusts else None
        self.hooked: Cart | Plug | Box | None = None
        self._rearmed = True
        self._hook_offset = np.zeros(3)  # tip - handle at capture: the hook spring's rest offset
        self.payload_version = 0
        self.wrench_body = np.zeros(6)
        self._state = WorldState(surface_forces={name: np.zeros(3) for name in self.surfaces.names})

    # --- per step ---------------------------------------------------------------------------
    def update(self, t: float, dt: float, p: np.ndarray, R: np.ndarray, v: np.ndarray,
               omega: np.ndarray) -> np.ndarray:
        """External body wrench [f; tau] (B1, about the origin) at time t for the true state."""
        P, V, F = self._P, self._V, self._F
        st = self._state
        st.t = t
        near = self.surfaces.near(p, self._bound)
        if near or self._hook_near(p):
            np.matmul(self.r_body, R.T, out=P)
            P += p
            _hat(omega, self._W_flat)
            np.matmul(self.r_body, self._W.T, out=self._Fb)  # rows omega x r_i (B1)
            np.matmul(self._Fb, R.T, out=V)
            V += v
            st.in_contact = near and self.surfaces.forces(P, V, self.radii, F)
            if not near:
                F[:] = 0.0
                self.surfaces.surface_force[:] = 0.0
            st.tool_contact_force_world[:] = F[0]
            self._hook_step(P[0], V[0], p, R, dt)
            F[0] += st.hook_force_world
        else:
            st.in_contact = False  # nothing within reach: F is not used (nothing hooked either)
            self.surfaces.surface_force[:] = 0.0
            st.tool_contact_force_world[:] = 0.0
            st.hook_force_world[:] = 0.0
            if self.cart is not None:
                self.cart.free_step(dt)
            self._rearmed = True
        w = self.wrench_body
        if st.in_contact or self.hooked is not None:
            np.matmul(F, R, out=self._Fb)  # rows R^T f_i
            w[:3] = _sum(self._Fb, axis=0)  # = .sum(axis=0) without the method wrapper
            M = (self._Fb.T @ self.r_body).tolist()  # sum_i f_i r_i^T -> torque sum_i r_i x f_i
            w[3:] = (M[2][1] - M[1][2], M[0][2] - M[2][0], M[1][0] - M[0][1])
        else:
            w[:] = 0.0
        if self.box is not None and self.box.attached:
            self._carry_box(p, R, v, omega, w, dt)
        st.pull_force_world[:] = 0.0
        for pull in self.pulls:
            f = pull.force_world(t)
            if _any(f):
                st.pull_force_world += f
                fb = R.T @ f
                w[:3] += fb
                w[3:] += _cross(pull.point_body, fb)
        if self.gusts is not None:
            st.gust_force_world[:] = self.gusts.force_world(t)
            w[:3] += R.T @ st.gust_force_world
        return w

    def _hook_step(self, tip: np.ndarray, v_tip: np.ndarray, p: np.ndarray, R: np.ndarray,
                   dt: float) -> None:
        st = self._state
        hook = self.config.hook
        if self.cart is not None and self.hooked is not self.cart:
            self.cart.free_step(dt)
        if self.hooked is None:
            st.hook_force_world[:] = 0.0
            dists = [(float(np.linalg.norm(tip - o.handle_world())), o) for o in self._hookables()]
            if not self._rearmed:
                self._rearmed = all(d > 2.0 * hook.capture_radius for d, _ in dists)
                return
            for d, obj in dists:
                if d <= hook.capture_radius:
                    self.hooked = obj
                    self._hook_offset[:] = tip - obj.handle_world()  # engage without a snap
                    if obj is self.box:
                        obj.attach(p, R)
                        self.payload_version += 1
                    break
            return
        if self.hooked is self.box:
            st.hook_force_world[:] = 0.0  # rigid payload: its effect is in the body inertia
            return
        f = self.hooked.hooked_force(tip - self._hook_offset, v_tip, dt)
        if float(np.linalg.norm(f)) > hook.max_force:
            self.unhook()
            f = np.zeros(3)
        st.hook_force_world[:] = f
        plug = self.plug
        if plug is not None and self.hooked is plug and plug.detached and np.isnan(plug.t_detach):
            plug.t_detach = st.t

    def _hook_near(self, p: np.ndarray) -> bool:
        """Broad phase for the hook: something hooked, or a handle within reach of the tip."""
        if self.hooked is not None:
            return True
        for obj in self._hookables():
            d = obj.handle_world() - p
            if d @ d < self._handle_bound**2:
                return True
        return False

    def _hookables(self) -> list:
        objs = [self.cart, self.plug]
        if self.box is not None and not self.box.attached:
            objs.append(self.box)
        return [o for o in objs if o is not None and not (o is self.plug and o.detached)]

    def _carry_box(self, p, R, v, omega, w: np.ndarray, dt: float) -> None:
        box = self.box
        P, V, radii, F = self._bx
        P[0] = p + R @ box.bottom_body
        V[0] = v + R @ _cross(omega, box.bottom_body)
        surf_before = self.surfaces.surface_force.copy()
        touching = self.surfaces.forces(P, V, radii, F)
        self.surfaces.surface_force += surf_before
        if touching:
            fb = R.T @ F[0]
            w[:3] += fb
            w[3:] += _cross(box.bottom_body, fb)
            self._state.in_contact = True
        n = self.surfaces
        gap = float(np.min(P[0] @ n.n.T - n.offset)) if n.n_planes else float("inf")
        supported = touching and F[0, 2] > 0.5 * box.c.mass * 9.81
        if box.carried(p, R, gap, supported, dt):
            self.unhook()

    # --- commands and queries ------------------------------------------------------------------
    def unhook(self) -> None:
        """Release whatever the hook holds (a carried box is set down where it is)."""
        if self.hooked is self.box and self.box is not None:
            if self.box.attached:
                self.box.release()
            self.payload_version += 1
        self.hooked = None
        self._rearmed = False
        self._state.hook_force_world[:] = 0.0

    def payload(self) -> tuple[float, np.ndarray, np.ndarray] | None:
        """(mass, CoM in B1, inertia about the CoM in B1) of the rigidly carried box, if any."""
        b = self.box
        if b is None or not b.attached:
            return None
        return b.c.mass, b.com_body, b.inertia_body

    def state(self) -> WorldState:
        """A copy of the world snapshot of the latest update (metrics only)."""
        st = self._state
        for name, f in zip(self.surfaces.names, self.surfaces.surface_force, strict=True):
            st.surface_forces[name][:] = f
        st.contact_force_world[:] = self.surfaces.surface_force.sum(axis=0)
        st.hooked = {id(self.cart): "cart", id(self.plug): "plug", id(self.box): "box"}.get(
            id(self.hooked), "") if self.hooked is not None else ""
        if self.cart is not None:
            st.cart_position, st.cart_velocity = self.cart.s, self.cart.sdot
            st.cart_handle_world[:] = self.cart.handle_world()
        if self.plug is not None:
            st.plug_detached = self.plug.detached
            st.plug_peak_force = self.plug.peak_force
            st.plug_detach_time = self.plug.t_detach
        if self.box is not None:
            st.box_state = self.box.state
            st.box_center_world[:] = self.box.center
        st.wrench_body[:] = self.wrench_body
        return _copy_state(st)


def _hat(w: np.ndarray, out_flat: np.ndarray) -> None:
    """hat(w) into a flat (9,) view of a 3x3 buffer (one write)."""
    x, y, z = w.tolist()
    out_flat[:] = (0.0, -z, y, z, 0.0, -x, -y, x, 0.0)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array((a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]))


def _copy_state(st: WorldState) -> WorldState:
    out = WorldState(**{k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in vars(st).items()})
    out.surface_forces = {k: v.copy() for k, v in st.surface_forces.items()}
    return out
