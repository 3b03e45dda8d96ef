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
from sim_backend.contact import SurfaceSet, box_normal_depth
from sim_backend.disturbance import Gusts, ManualPull
from sim_backend.objects import Box, Cart, Plug
from sim_backend.world_config import WorldConfig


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
        self._handle_bound = float(np.linalg.norm(self.r_body[0])) + 2.0 * config.hook.capture_radius + 0.05
        self._handle_bound2 = self._handle_bound**2
        # per point (r_x, r_y, r_z, radius, reach): no surface farther than reach from the B1 origin can
        # touch the sphere (|r_i| + radius, plus a rounding margin)
        self._pts = [(*r, rad, float(np.linalg.norm(r)) + rad + 1e-9)
                     for r, rad in zip(self.r_body.tolist(), self.radii.tolist(), strict=True)]
        self._reach_max = max(pt[4] for pt in self._pts)
        self._planes = self.surfaces.planes
        self._boxes = self.surfaces.boxes
        self._n_planes = self.surfaces.n_planes
        # latest per-surface and tool-tip contact forces, pull and gust forces (W), for state()
        self._sf: dict[int, list[float]] = {}
        self._tip: list[float] | None = None
        self._pull_f: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._gust_f: np.ndarray | None = None
        self.wrench_nonzero = False  # the latest wrench_body is not all zeros
        self._bx = (np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1), np.zeros((1, 3)))
        self.cart = Cart(config.cart, config.hook) if config.cart else None
        self.plug = Plug(config.plug, config.hook) if config.plug else None
        self.box = Box(config.box) if config.box else None
        self.pulls = [ManualPull(c) for c in config.pulls]
        self.gusts = Gusts(config.gusts) if config.gusts else None
        self.hooked: Cart | Plug | Box | None = None
        self._hook_possible = any(o is not None for o in (self.cart, self.plug, self.box))
        self._rearmed = True
        self._hook_offset = np.zeros(3)  # tip - handle at capture: the hook spring's rest offset
        self.payload_version = 0
        self.wrench_body = np.zeros(6)
        self._state = WorldState(surface_forces={name: np.zeros(3) for name in self.surfaces.names})

    # --- per step ---------------------------------------------------------------------------
    def update(self, t: float, dt: float, p: np.ndarray, R: np.ndarray, v: np.ndarray | None,
               omega: np.ndarray, v_body: np.ndarray | None = None) -> np.ndarray:
        """External body wrench [f; tau] (B1, about the origin) at time t for the true state.

        ``v`` is the world-frame velocity of the B1 origin; it may be None when ``v_body`` (= R^T v)
        is given instead (it is then rotated only if a contact point needs it).

        Python-float arithmetic throughout (a handful of points and surfaces); the narrow phase runs
        only for the points a surface can reach (a point at r_i with sphere radius rad_i is at most
        reach_i = |r_i| + rad_i from the B1 origin), the world-frame point velocities only for
        touching points, and the report arrays of :meth:`state` are filled when it is called."""
        st = self._state
        st.t = t
        px, py, pz = np.asarray(p, float).tolist()
        pts = self._pts
        Rl = None  # R row-major as 9 floats, when first needed
        pf: dict[int, list[float]] = {}  # world contact force per touching point
        sf: dict[int, list[float]] = {}  # world contact force per surface
        hit = False
        vel: dict[int, tuple[float, float, float]] = {}  # world velocity per touching point
        vw = None  # world velocity of the B1 origin, when first needed
        point_force = self.surfaces.point_force

        def touch(i: int, rx: float, ry: float, rz: float, depth: float, nx: float, ny: float, nz: float,
                  surface: int) -> None:
            """Contact force of point i (body offset r) at this depth along normal n: add it to the
            point's and the surface's totals (point velocity computed once per step and point)."""
            nonlocal vw
            V = vel.get(i)
            if V is None:
                if vw is None:
                    vw = _vworld(Rl, v, v_body)
                V = vel[i] = _point_velocity(Rl, omega, rx, ry, rz, vw)
            f = point_force(depth, nx, ny, nz, *V)
            if f is not None:
                _acc(pf, i, f)
                _acc(sf, surface, f)
        for s, (nx, ny, nz, off) in enumerate(self._planes):
            d0 = nx * px + ny * py + nz * pz - off  # height of the B1 origin above the plane
            if d0 >= self._reach_max:
                continue
            if Rl is None:
                Rl = np.asarray(R, float).ravel().tolist()
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = Rl
            # gap_i = n . (p + R r_i) - off - rad_i = d0 + (R^T n) . r_i - rad_i
            mx, my, mz = r00 * nx + r10 * ny + r20 * nz, r01 * nx + r11 * ny + r21 * nz, r02 * nx + r12 * ny + r22 * nz
            for i, (rx, ry, rz, rad, reach) in enumerate(pts):
                if d0 >= reach:
                    continue
                gap = d0 + (mx * rx + my * ry + mz * rz) - rad
                if gap < 0.0:
                    hit = True
                    touch(i, rx, ry, rz, -gap, nx, ny, nz, s)
        for b, (cx, cy, cz, hx, hy, hz) in enumerate(self._boxes):
            ex, ey, ez = abs(px - cx), abs(py - cy), abs(pz - cz)
            for i, (rx, ry, rz, rad, reach) in enumerate(pts):
                if ex >= hx + reach or ey >= hy + reach or ez >= hz + reach:
                    continue
                if Rl is None:
                    Rl = np.asarray(R, float).ravel().tolist()
                P = _point(Rl, rx, ry, rz, px, py, pz)
                qx, qy, qz = P[0] - cx, P[1] - cy, P[2] - cz
                if abs(qx) - hx - rad < 0.0 and abs(qy) - hy - rad < 0.0 and abs(qz) - hz - rad < 0.0:
                    nx, ny, nz, depth = box_normal_depth(qx, qy, qz, hx, hy, hz, rad)
                    if depth > 0.0:
                        hit = True
                        touch(i, rx, ry, rz, depth, nx, ny, nz, self._n_planes + b)
        st.in_contact = hit
        self._sf = sf
        self._tip = pf.get(0)  # contact only (the hook force is added to pf[0] as a new list below)
        # the hook: only when something is hooked or a handle is within reach of the tip
        if self._hook_possible and self._hook_near(px, py, pz):
            if Rl is None:
                Rl = np.asarray(R, float).ravel().tolist()
            rx, ry, rz = pts[0][:3]
            V = vel.get(0)
            if V is None:
                if vw is None:
                    vw = _vworld(Rl, v, v_body)
                V = _point_velocity(Rl, omega, rx, ry, rz, vw)
            tip = np.array(_point(Rl, rx, ry, rz, px, py, pz))
            self._hook_step(tip, np.array(V), np.asarray(p, float), np.asarray(R, float), dt)
            if self.hooked is not None and self.hooked is not self.box:
                hf = st.hook_force_world.tolist()
                f = pf.get(0)
                pf[0] = hf if f is None else [f[0] + hf[0], f[1] + hf[1], f[2] + hf[2]]
        else:  # nothing to hook within reach (so nothing hooked: the hook force is already zero)
            if self.cart is not None:
                self.cart.free_step(dt)
            self._rearmed = True
        # body wrench: sum_i [R^T f_i; r_i x R^T f_i] over the touching points (in index order)
        fx = fy = fz = tx = ty = tz = 0.0
        if pf:
            for i in sorted(pf) if len(pf) > 1 else pf:
                bx, by, bz, qx, qy, qz = _body_wrench(Rl, *pf[i], *pts[i][:3])
                fx, fy, fz, tx, ty, tz = fx + bx, fy + by, fz + bz, tx + qx, ty + qy, tz + qz
        w = self.wrench_body
        if self.box is not None and self.box.attached:
            w[:] = (fx, fy, fz, tx, ty, tz)
            vn = np.asarray(v, float) if v is not None else np.asarray(R, float) @ v_body
            self._carry_box(np.asarray(p, float), np.asarray(R, float), vn, np.asarray(omega, float), w, dt)
            fx, fy, fz, tx, ty, tz = w.tolist()
        if self.pulls:
            gx = gy = gz = 0.0
            for pull in self.pulls:
                m = pull.magnitude(t)
                if m != 0.0:
                    if Rl is None:
                        Rl = np.asarray(R, float).ravel().tolist()
                    dx, dy, dz = pull.direction_list
                    ax, ay, az = m * dx, m * dy, m * dz
                    gx, gy, gz = gx + ax, gy + ay, gz + az
                    bx, by, bz, qx, qy, qz = _body_wrench(Rl, ax, ay, az, *pull.point_list)
                    fx, fy, fz, tx, ty, tz = fx + bx, fy + by, fz + bz, tx + qx, ty + qy, tz + qz
            self._pull_f = (gx, gy, gz)
        if self.gusts is not None:
            g = self.gusts.force_world(t)  # the gusts' buffer, valid until the next update
            self._gust_f = g
            ax, ay, az = g.tolist()
            if ax != 0.0 or ay != 0.0 or az != 0.0:
                if Rl is None:
                    Rl = np.asarray(R, float).ravel().tolist()
                r00, r01, r02, r10, r11, r12, r20, r21, r22 = Rl
                fx += r00 * ax + r10 * ay + r20 * az
                fy += r01 * ax + r11 * ay + r21 * az
                fz += r02 * ax + r12 * ay + r22 * az
        nonzero = fx != 0.0 or fy != 0.0 or fz != 0.0 or tx != 0.0 or ty != 0.0 or tz != 0.0
        if nonzero or self.wrench_nonzero:
            w[:] = (fx, fy, fz, tx, ty, tz)
            self.wrench_nonzero = nonzero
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

    def _hook_near(self, px: float, py: float, pz: float) -> bool:
        """Broad phase for the hook: something hooked, or a handle within reach of the tip."""
        if self.hooked is not None:
            return True
        for obj in self._hookables():
            hx, hy, hz = obj.handle_world().tolist()
            dx, dy, dz = hx - px, hy - py, hz - pz
            if dx * dx + dy * dy + dz * dz < self._handle_bound2:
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
        surfaces = self.surfaces
        touching = surfaces.forces(P, V, radii, F)
        if touching:
            for s, f in enumerate(surfaces.surface_force.tolist()):
                if f[0] != 0.0 or f[1] != 0.0 or f[2] != 0.0:
                    _acc(self._sf, s, f)
            fb = R.T @ F[0]
            w[:3] += fb
            w[3:] += _cross(box.bottom_body, fb)
            self._state.in_contact = True
        gap = float(np.min(P[0] @ surfaces.n.T - surfaces.offset)) if surfaces.n_planes else float("inf")
        supported = touching and F[0, 2] > 0.5 * box.c.mass * 9.81
        if box.carried(p, R, gap, supported, dt):
            self.unhook()

    # --- commands and queries ------------------------------------------------------------------
    @property
    def in_contact(self) -> bool:
        """Any surface touched the vehicle (or the carried box) in the latest update."""
        return self._state.in_contact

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
        sfa = self.surfaces.surface_force
        sfa[:] = 0.0
        for s, f in self._sf.items():
            sfa[s] = f
        for name, f in zip(self.surfaces.names, sfa, strict=True):
            st.surface_forces[name][:] = f
        st.contact_force_world[:] = sfa.sum(axis=0)
        st.tool_contact_force_world[:] = self._tip if self._tip is not None else _ZERO3
        st.pull_force_world[:] = self._pull_f
        if self._gust_f is not None:
            st.gust_force_world[:] = self._gust_f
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


_ZERO3 = (0.0, 0.0, 0.0)


def _point(Rl: list[float], rx: float, ry: float, rz: float, px: float, py: float,
           pz: float) -> tuple[float, float, float]:
    """p + R r (R row-major as 9 floats)."""
    return (Rl[0] * rx + Rl[1] * ry + Rl[2] * rz + px, Rl[3] * rx + Rl[4] * ry + Rl[5] * rz + py,
            Rl[6] * rx + Rl[7] * ry + Rl[8] * rz + pz)


def _vworld(Rl: list[float], v: np.ndarray | None, v_body: np.ndarray | None) -> tuple[float, float, float]:
    """World velocity of the B1 origin: v, or R v_body."""
    if v is not None:
        return tuple(np.asarray(v, float).tolist())
    bx, by, bz = np.asarray(v_body, float).tolist()
    return (Rl[0] * bx + Rl[1] * by + Rl[2] * bz, Rl[3] * bx + Rl[4] * by + Rl[5] * bz,
            Rl[6] * bx + Rl[7] * by + Rl[8] * bz)


def _point_velocity(Rl: list[float], omega: np.ndarray, rx: float, ry: float, rz: float,
                    vw: tuple[float, float, float]) -> tuple[float, float, float]:
    """v + R (omega x r) of a body point r."""
    wx, wy, wz = np.asarray(omega, float).tolist()
    cx, cy, cz = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx
    return (Rl[0] * cx + Rl[1] * cy + Rl[2] * cz + vw[0], Rl[3] * cx + Rl[4] * cy + Rl[5] * cz + vw[1],
            Rl[6] * cx + Rl[7] * cy + Rl[8] * cz + vw[2])


def _body_wrench(Rl: list[float], wx: float, wy: float, wz: float, rx: float, ry: float,
                 rz: float) -> tuple[float, float, float, float, float, float]:
    """World force (wx, wy, wz) at body point r -> (f, r x f) in B1: f = R^T w."""
    bx = Rl[0] * wx + Rl[3] * wy + Rl[6] * wz
    by = Rl[1] * wx + Rl[4] * wy + Rl[7] * wz
    bz = Rl[2] * wx + Rl[5] * wy + Rl[8] * wz
    return bx, by, bz, ry * bz - rz * by, rz * bx - rx * bz, rx * by - ry * bx


def _acc(d: dict[int, list[float]], key: int, f: tuple[float, float, float]) -> None:
    a = d.get(key)
    if a is None:
        d[key] = list(f)
    else:
        a[0] += f[0]
        a[1] += f[1]
        a[2] += f[2]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array((a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]))


def _copy_state(st: WorldState) -> WorldState:
    out = WorldState(**{k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in vars(st).items()})
    out.surface_forces = {k: v.copy() for k, v in st.surface_forces.items()}
    return out
