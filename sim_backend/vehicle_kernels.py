"""Compiled per-step physics of the simulated vehicle and its world (``teleop.jit.kernel``).

These functions ARE the implementation: :class:`~sim_backend.rotors.ActuatorBank`,
:class:`~sim_backend.rigid_body.RigidBody`, :class:`~sim_backend.contact.SurfaceSet`,
:class:`~sim_backend.world.World`, :class:`~sim_backend.sensors.SensorModel` and
:class:`~sim_backend.vehicle_sim.VehicleSim` call them (pinocchio keeps the rigid-body dynamics and the
Lie-group integration; numba cannot call it). One 1 kHz vehicle step is
``vehicle_forces`` (rotor lags, servo rate limits, produced thrust, allocation to the body wrench,
attitude from the quaternion, contact narrow phase, penalty / friction forces, pulls and gusts) ->
``pin.aba`` -> ``semi_implicit_velocity`` -> ``pin.integrate`` -> ``commit_state`` (the new
configuration and the sensor ring entry).

Conventions: W world frame, B1 body frame (rotor centre); forces in N, torques in N m, SI throughout.
R = R_world_body (3x3, row-major), so a body vector r is R r in W and a world force f is R^T f in B1.
Kernels take arrays and scalars only, write into buffers their callers preallocate (shapes checked in
the Python constructors: numba does not bounds-check) and never raise. Per-step arithmetic is written
in the same order as the NumPy / float code it replaced, so results equal it bit for bit except for
the sums NumPy left to BLAS: the allocation product B [T cos; T sin] and the 3-vector dots of the
cart's rail force, the plug's pull and the carried box's bottom force (last-bit differences; with the
allocation product done by NumPy, a 16 s closed loop equals the old code bit for bit).
"""

from __future__ import annotations

import math

from teleop.jit import kernel

G = 9.81  # gravitational acceleration [m/s^2]

# --- small pieces --------------------------------------------------------------------------------


@kernel
def thrust_factor(t, thrust_scale, sag_per_min, sag_floor):
    """Real thrust per commanded rotor thrust at flight time t [s]: the thrust coefficient times a
    linear battery sag ``1 - sag_per_min t / 60`` that never drops below ``sag_floor``."""
    sag = max(sag_floor, 1.0 - sag_per_min * t / 60.0)
    return thrust_scale * sag


@kernel
def quat_to_rot(x, y, z, w, R):
    """R (3x3) of the unit quaternion (x, y, z, w)."""
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - z * w)
    R[0, 2] = 2 * (x * z + y * w)
    R[1, 0] = 2 * (x * y + z * w)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - x * w)
    R[2, 0] = 2 * (x * z - y * w)
    R[2, 1] = 2 * (y * z + x * w)
    R[2, 2] = 1 - 2 * (x * x + y * y)


@kernel
def rotation_from_q(q, R):
    """R_world_body from a free-flyer configuration q = [p_world (3); quaternion xyzw (4)]."""
    quat_to_rot(q[3], q[4], q[5], q[6], R)


@kernel
def actuator_step(xs, a_thrust, a_tilt, lim):
    """One exact first-order step of the rotor lags and the servo responses (in place).

    xs: (4, n) [thrust [N]; tilt [rad]; thrust setpoint; tilt setpoint]. Thrust: T += a_T (T_sp - T)
    with a_T = 1 - exp(-dt / tau_rotor) (stays within the hull of the clipped setpoints). Tilt: the
    step a_s (sp - tilt), a_s = 1 - exp(-dt / tau_tilt), limited to +-lim = tilt_rate_max dt."""
    for i in range(xs.shape[1]):
        xs[0, i] += (xs[2, i] - xs[0, i]) * a_thrust
        d = (xs[3, i] - xs[1, i]) * a_tilt
        if d > lim:
            d = lim
        elif d < -lim:
            d = -lim
        xs[1, i] += d


@kernel
def actuator_setpoint(cmd, xs, T_min, T_max, clipped):
    """Accept setpoints cmd (2, n) = [thrust [N]; tilt [rad]] into xs (4, n) rows 2, 3 (see
    :func:`actuator_step`); returns 1 * (a non-finite element) + 2 * (a thrust outside the limits).

    A non-finite element keeps that actuator's last finite setpoint. Thrust is clipped to
    [T_min, T_max] (``clipped`` (n,) flags which). Continuous servos: a tilt is wrapped into (-pi, pi]
    about the current servo angle x: x + atan2(sin(a - x), cos(a - x)), the equivalent angle (mod 2 pi)
    closest to it."""
    n = xs.shape[1]
    code = 0
    for i in range(n):
        if not (math.isfinite(cmd[0, i]) and math.isfinite(cmd[1, i])):
            code = 1
    for i in range(n):
        T, a = cmd[0, i], cmd[1, i]
        if not math.isfinite(T):
            T = xs[2, i]
        if not math.isfinite(a):
            a = xs[3, i]
        clip = T < T_min or T > T_max
        clipped[i] = clip
        if clip:
            code |= 2
        xs[2, i] = min(max(T, T_min), T_max)
        x = xs[1, i]
        d = a - x
        xs[3, i] = x + math.atan2(math.sin(d), math.cos(d))
    return code


@kernel
def rotor_wrench(xs, tf, B2, rotor, w_act):
    """Produced thrust T = tf xs[0] (thrust factor times the rotor states) and the planar thrusts into
    rotor (3, n) = [T; T cos(theta); T sin(theta)], then the allocation w_act = B [T cos; T sin] =
    [f_B1; tau_B1] (B's columns grouped as [cos columns | sin columns] in B2 (6, 2n))."""
    n = xs.shape[1]
    for i in range(n):
        T = xs[0, i] * tf
        rotor[0, i] = T
        rotor[1, i] = math.cos(xs[1, i]) * T
        rotor[2, i] = math.sin(xs[1, i]) * T
    for r in range(6):
        s = 0.0
        for j in range(n):
            s += B2[r, j] * rotor[1, j]
        for j in range(n):
            s += B2[r, n + j] * rotor[2, j]
        w_act[r] = s


@kernel
def semi_implicit_velocity(a, v, vdt, dt):
    """Semi-implicit Euler, velocity half: v += a dt, then vdt = v dt (the tangent step to integrate)."""
    for i in range(v.shape[0]):
        v[i] += a[i] * dt
        vdt[i] = v[i] * dt


@kernel
def ring_push(ring, slot, t, q, v):
    """Sensor ring row ``slot`` = [0 (a body sample), t, q (7), v_body (6), unused]."""
    row = ring[slot]
    row[0] = 0.0
    row[1] = t
    for i in range(q.shape[0]):
        row[2 + i] = q[i]
    for i in range(v.shape[0]):
        row[2 + q.shape[0] + i] = v[i]


@kernel
def commit_state(q_new, q, v, ring, slot, t):
    """q = q_new (pinocchio's integrate result); with slot >= 0 also :func:`ring_push` of the new
    state (t, q, v) into the sensor ring."""
    for i in range(q.shape[0]):
        q[i] = q_new[i]
    if slot >= 0:
        ring_push(ring, slot, t, q, v)


# --- contact -------------------------------------------------------------------------------------


@kernel
def box_normal_depth(qx, qy, qz, hx, hy, hz, r):
    """Outward normal and penetration (nx, ny, nz, depth) of a sphere of radius r whose centre is q
    relative to the centre of an axis-aligned box of half extents h. A centre inside the box is
    pushed out through the nearest face."""
    dx = qx - min(max(qx, -hx), hx)  # q - clip(q, -h, h)
    dy = qy - min(max(qy, -hy), hy)
    dz = qz - min(max(qz, -hz), hz)
    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
    if dist > 1e-12:
        return dx / dist, dy / dist, dz / dist, r - dist
    ix, iy, iz = hx - abs(qx), hy - abs(qy), hz - abs(qz)
    if ix <= iy and ix <= iz:  # the first smallest, like list.index(min(...))
        return (1.0 if qx >= 0.0 else -1.0), 0.0, 0.0, r + ix
    if iy <= iz:
        return 0.0, (1.0 if qy >= 0.0 else -1.0), 0.0, r + iy
    return 0.0, 0.0, (1.0 if qz >= 0.0 else -1.0), r + iz


@kernel
def point_force(depth, nx, ny, nz, vx, vy, vz, cc):
    """Penalty force on a sphere penetrating ``depth`` [m] along the outward normal n at velocity v (W):
    F_n = k depth - c v_n along n (compression only: none when it would pull), plus regularised
    Coulomb friction F_t = -mu F_n v_t / sqrt(|v_t|^2 + v_s^2) with v_s = max(slip_velocity,
    mu F_n / friction_damping_max) (the stick slope stays below friction_damping_max).
    cc = [k, c, mu, slip_velocity, friction_damping_max, ...]. Returns (pushes, fx, fy, fz)."""
    vn = nx * vx + ny * vy + nz * vz
    fn = cc[0] * depth - cc[1] * vn
    if fn <= 0.0:
        return False, 0.0, 0.0, 0.0
    tx, ty, tz = vx - vn * nx, vy - vn * ny, vz - vn * nz
    mu_fn = cc[2] * fn
    v_s = max(cc[3], mu_fn / cc[4])
    s = mu_fn / math.sqrt(tx * tx + ty * ty + tz * tz + v_s * v_s)
    return True, fn * nx - s * tx, fn * ny - s * ty, fn * nz - s * tz


@kernel
def body_point(R, rx, ry, rz, px, py, pz):
    """p + R r: the world position of body point r (B1) when B1 is at p."""
    return (R[0, 0] * rx + R[0, 1] * ry + R[0, 2] * rz + px, R[1, 0] * rx + R[1, 1] * ry + R[1, 2] * rz + py,
            R[2, 0] * rx + R[2, 1] * ry + R[2, 2] * rz + pz)


@kernel
def point_velocity(R, rx, ry, rz, vwx, vwy, vwz, wx, wy, wz):
    """v + R (omega x r): the world velocity of body point r (B1 origin at world velocity v, body
    rate omega in B1)."""
    cx, cy, cz = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx
    return body_point(R, cx, cy, cz, vwx, vwy, vwz)


@kernel
def _touch(i, depth, nx, ny, nz, surface, R, vwx, vwy, vwz, wx, wy, wz, pts, cc, ps, ss):
    """Contact force of point i at this depth along n: added to its point's and its surface's totals.
    The point's world velocity v + R (omega x r_i) is computed once per step (ps[i, 7] flags it)."""
    if ps[i, 7] == 0.0:
        ps[i, 4], ps[i, 5], ps[i, 6] = point_velocity(R, pts[i, 0], pts[i, 1], pts[i, 2], vwx, vwy, vwz, wx, wy, wz)
        ps[i, 7] = 1.0
    ok, fx, fy, fz = point_force(depth, nx, ny, nz, ps[i, 4], ps[i, 5], ps[i, 6], cc)
    if ok:
        ps[i, 0] += fx
        ps[i, 1] += fy
        ps[i, 2] += fz
        ps[i, 3] = 1.0
        ss[surface, 0] += fx
        ss[surface, 1] += fy
        ss[surface, 2] += fz
        ss[surface, 3] = 1.0


@kernel
def contact_stage(px, py, pz, R, vwx, vwy, vwz, wx, wy, wz, pts, planes, boxes, cc, ps, ss, tip):
    """Narrow phase and contact forces of the vehicle's spheres against all surfaces. Any touch?

    p: B1 origin in W; R = R_world_body; vw: world velocity of the B1 origin; w: body rate (B1).
    pts (N, 5): per sphere [r_x, r_y, r_z (B1), radius, reach = |r| + radius (+ margin)];
    planes (P, 4): [n (outward, unit), n . point]; boxes (M, 6): [centre, half extents] (W);
    cc: [k, c, mu, v_s, fd_max, reach_max]. Outputs (zeroed here): ps (N, 8) per point [world force (3),
    1 where a force acts, world velocity (3), 1 where it was computed (touching points)], ss (P + M, 4)
    per surface [world force (3), 1 where a force acts], tip (6,) [position, velocity] of point 0 (the
    tool tip: the hook uses it) in W.
    Broad phase: a plane farther than reach_i from the B1 origin cannot touch sphere i (planes
    farther than reach_max are skipped whole), nor a box whose slab distance exceeds reach_i."""
    ps[:] = 0.0
    ss[:] = 0.0
    n_pts = pts.shape[0]
    n_planes = planes.shape[0]
    reach_max = cc[5]
    hit = False
    for s in range(n_planes):
        nx, ny, nz, off = planes[s, 0], planes[s, 1], planes[s, 2], planes[s, 3]
        d0 = nx * px + ny * py + nz * pz - off  # height of the B1 origin above the plane
        if d0 >= reach_max:
            continue
        # gap_i = n . (p + R r_i) - off - rad_i = d0 + (R^T n) . r_i - rad_i
        mx = R[0, 0] * nx + R[1, 0] * ny + R[2, 0] * nz
        my = R[0, 1] * nx + R[1, 1] * ny + R[2, 1] * nz
        mz = R[0, 2] * nx + R[1, 2] * ny + R[2, 2] * nz
        for i in range(n_pts):
            if d0 >= pts[i, 4]:
                continue
            gap = d0 + (mx * pts[i, 0] + my * pts[i, 1] + mz * pts[i, 2]) - pts[i, 3]
            if gap < 0.0:
                hit = True
                _touch(i, -gap, nx, ny, nz, s, R, vwx, vwy, vwz, wx, wy, wz, pts, cc, ps, ss)
    for b in range(boxes.shape[0]):
        cx, cy, cz = boxes[b, 0], boxes[b, 1], boxes[b, 2]
        hx, hy, hz = boxes[b, 3], boxes[b, 4], boxes[b, 5]
        ex, ey, ez = abs(px - cx), abs(py - cy), abs(pz - cz)
        for i in range(n_pts):
            reach = pts[i, 4]
            if ex >= hx + reach or ey >= hy + reach or ez >= hz + reach:
                continue
            rx, ry, rz, rad = pts[i, 0], pts[i, 1], pts[i, 2], pts[i, 3]
            Px, Py, Pz = body_point(R, rx, ry, rz, px, py, pz)
            qx, qy, qz = Px - cx, Py - cy, Pz - cz
            if abs(qx) - hx - rad < 0.0 and abs(qy) - hy - rad < 0.0 and abs(qz) - hz - rad < 0.0:
                nx, ny, nz, depth = box_normal_depth(qx, qy, qz, hx, hy, hz, rad)
                if depth > 0.0:
                    hit = True
                    _touch(i, depth, nx, ny, nz, n_planes + b, R, vwx, vwy, vwz, wx, wy, wz, pts, cc, ps, ss)
    if n_pts > 0:
        rx, ry, rz = pts[0, 0], pts[0, 1], pts[0, 2]
        tip[0], tip[1], tip[2] = body_point(R, rx, ry, rz, px, py, pz)
        if ps[0, 7] == 0.0:
            tip[3], tip[4], tip[5] = point_velocity(R, rx, ry, rz, vwx, vwy, vwz, wx, wy, wz)
        else:
            tip[3], tip[4], tip[5] = ps[0, 4], ps[0, 5], ps[0, 6]
    return hit


@kernel
def add_body_wrench(R, fx, fy, fz, rx, ry, rz, w):
    """w += [R^T f; r x R^T f]: a world force f at body point r as a B1 wrench about the origin."""
    bx = R[0, 0] * fx + R[1, 0] * fy + R[2, 0] * fz
    by = R[0, 1] * fx + R[1, 1] * fy + R[2, 1] * fz
    bz = R[0, 2] * fx + R[1, 2] * fy + R[2, 2] * fz
    w[0] = w[0] + bx
    w[1] = w[1] + by
    w[2] = w[2] + bz
    w[3] = w[3] + (ry * bz - rz * by)
    w[4] = w[4] + (rz * bx - rx * bz)
    w[5] = w[5] + (rx * by - ry * bx)


@kernel
def wrench_stage(R, pts, ps, ext, n_ext, w, mode):
    """External body wrench w [f; tau] (B1, about the origin). Returns whether w is non-zero.

    mode & 1: w = sum over the touching points (index order; ps as in :func:`contact_stage`) of their
    world forces at r_i;
    mode & 2: w += the forces of the first ``n_ext`` rows of ext (m, 7) [scale, direction (W), r (B1)]:
    f = scale direction at r (the pulls: [magnitude, unit direction, point]; the gust: [1, force, 0]);
    a zero force adds nothing."""
    if mode & 1:
        w[:] = 0.0
        for i in range(pts.shape[0]):
            if ps[i, 3] != 0.0:
                add_body_wrench(R, ps[i, 0], ps[i, 1], ps[i, 2], pts[i, 0], pts[i, 1], pts[i, 2], w)
    if mode & 2:
        for j in range(n_ext):
            c = ext[j, 0]
            fx, fy, fz = c * ext[j, 1], c * ext[j, 2], c * ext[j, 3]
            if fx != 0.0 or fy != 0.0 or fz != 0.0:
                add_body_wrench(R, fx, fy, fz, ext[j, 4], ext[j, 5], ext[j, 6], w)
    return w[0] != 0.0 or w[1] != 0.0 or w[2] != 0.0 or w[3] != 0.0 or w[4] != 0.0 or w[5] != 0.0


@kernel
def world_contact(p, R, v, v_is_body, omega, pts, planes, boxes, cc, ps, ss, tip):
    """:func:`contact_stage` for a state given as arrays (``v`` is R^T p_dot when ``v_is_body``)."""
    if v_is_body:
        vwx, vwy, vwz = body_point(R, v[0], v[1], v[2], 0.0, 0.0, 0.0)
    else:
        vwx, vwy, vwz = v[0], v[1], v[2]
    return contact_stage(p[0], p[1], p[2], R, vwx, vwy, vwz, omega[0], omega[1], omega[2], pts, planes, boxes,
                         cc, ps, ss, tip)


@kernel
def surface_forces(P, V, radii, planes, boxes, cc, F, sf):
    """Every sphere (centres P (N, 3), velocities V (N, 3), radii (N,)) against every surface: world
    forces F (N, 3) and per-surface sums sf (P + M, 3). Any contact? (no broad phase: the reference)."""
    F[:] = 0.0
    sf[:] = 0.0
    n_planes = planes.shape[0]
    hit = False
    for i in range(P.shape[0]):
        x, y, z, r = P[i, 0], P[i, 1], P[i, 2], radii[i]
        vx, vy, vz = V[i, 0], V[i, 1], V[i, 2]
        for s in range(n_planes):
            nx, ny, nz = planes[s, 0], planes[s, 1], planes[s, 2]
            gap = nx * x + ny * y + nz * z - planes[s, 3] - r
            if gap < 0.0:
                hit = True
                ok, fx, fy, fz = point_force(-gap, nx, ny, nz, vx, vy, vz, cc)
                if ok:
                    F[i, 0] += fx
                    F[i, 1] += fy
                    F[i, 2] += fz
                    sf[s, 0] += fx
                    sf[s, 1] += fy
                    sf[s, 2] += fz
        for b in range(boxes.shape[0]):
            hx, hy, hz = boxes[b, 3], boxes[b, 4], boxes[b, 5]
            qx, qy, qz = x - boxes[b, 0], y - boxes[b, 1], z - boxes[b, 2]
            if abs(qx) - hx - r < 0.0 and abs(qy) - hy - r < 0.0 and abs(qz) - hz - r < 0.0:
                nx, ny, nz, depth = box_normal_depth(qx, qy, qz, hx, hy, hz, r)
                if depth > 0.0:
                    hit = True
                    ok, fx, fy, fz = point_force(depth, nx, ny, nz, vx, vy, vz, cc)
                    if ok:
                        F[i, 0] += fx
                        F[i, 1] += fy
                        F[i, 2] += fz
                        sf[n_planes + b, 0] += fx
                        sf[n_planes + b, 1] += fy
                        sf[n_planes + b, 2] += fz
    return hit


# --- disturbances -------------------------------------------------------------------------------


@kernel
def gust_force(t, mean, gusts, n, f):
    """Wind force at time t into f (3,) [N], W: the mean plus raised-cosine pulses
    0.5 (1 - cos(2 pi (t - t0) / T)) peak of the first n rows of gusts (m, 5) [t0, T, peak (3)];
    finished pulses are dropped (the rows compacted in order). Returns the new count."""
    f[0], f[1], f[2] = mean[0], mean[1], mean[2]
    m = 0
    for j in range(n):
        x = (t - gusts[j, 0]) / gusts[j, 1]
        if x < 1.0:
            c = 0.5 * (1.0 - math.cos(2.0 * math.pi * x))
            f[0] += c * gusts[j, 2]
            f[1] += c * gusts[j, 3]
            f[2] += c * gusts[j, 4]
            if m != j:
                gusts[m, :] = gusts[j, :]
            m += 1
    return m


# --- hooked objects ------------------------------------------------------------------------------


@kernel
def cart_advance(state, par, f_rail, dt):
    """One step of a cart on its rail under the rail force f_rail [N] (semi-implicit Euler).

    state (2,) = [s, sdot] (position from the start [m], speed [m/s]); par = [mass, rolling_friction,
    viscous, travel_lo, travel_hi, ...]. Rolling resistance mu_r m g holds a cart at rest
    (|sdot| < 1e-6) unless the drive f_rail - c_v sdot exceeds it, otherwise opposes the motion (and
    cannot reverse it); the end stops clamp s and stop the cart."""
    s, sdot = state[0], state[1]
    mass = par[0]
    roll = par[1] * mass * G
    drive = f_rail - par[2] * sdot
    if abs(sdot) < 1e-6 and abs(drive) <= roll:
        state[1] = 0.0  # static: rolling resistance holds the cart
        return
    x = sdot if abs(sdot) >= 1e-6 else drive
    sign = 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)
    acc = (drive - roll * sign) / mass
    new = sdot + acc * dt
    sdot = 0.0 if sdot != 0.0 and new * sdot < 0.0 else new  # friction cannot reverse
    s += sdot * dt
    lo, hi = par[3], par[4]
    if not lo <= s <= hi:
        s = min(max(s, lo), hi)
        sdot = 0.0
    state[0], state[1] = s, sdot


@kernel
def cart_hooked(state, par, tip, v_tip, dt, f_tip):
    """Hook spring-damper on a cart's handle, then :func:`cart_advance` under its rail component.

    par = [mass, rolling_friction, viscous, travel_lo, travel_hi, k_hook, d_hook, h0 (3), u (3)]:
    the handle is h0 + s u (u the unit rail direction, W). f_tip (3,) = the force on the tool tip
    -k (tip - handle) - d (v_tip - sdot u) [N], W; the cart feels -f_tip."""
    s, sdot = state[0], state[1]
    k, d = par[5], par[6]
    f_rail = 0.0
    for j in range(3):
        u = par[10 + j]
        f = -k * (tip[j] - (par[7 + j] + s * u)) - d * (v_tip[j] - sdot * u)
        f_tip[j] = f
    f_rail = -f_tip[0] * par[10] + -f_tip[1] * par[11] + -f_tip[2] * par[12]
    cart_advance(state, par, f_rail, dt)


@kernel
def plug_hooked(tip, v_tip, handle, axis, k, d, f_tip):
    """Hook spring-damper on a seated plug: f_tip (3,) = -k (tip - handle) - d v_tip [N] (W) on the
    tool tip. Returns the pull out of the socket (the plug feels -f_tip; its component along the unit
    ``axis`` out of the socket) [N]: beyond the plug's break force it breaks away."""
    for j in range(3):
        f_tip[j] = -k * (tip[j] - handle[j]) - d * v_tip[j]
    return -(f_tip[0] * axis[0] + f_tip[1] * axis[1] + f_tip[2] * axis[2])


# --- the fused vehicle step ----------------------------------------------------------------------


@kernel
def vehicle_forces(t, world_mode, n_ext, xs, act_c, tf_c, B2, rotor, w, q, v, R, pts, planes, boxes, cc, ps, ss,
                   tip, ext, w_ext):
    """Everything of one vehicle step before the rigid-body dynamics; returns hit + 2 nonzero.

    1. actuators (:func:`actuator_step` on xs, act_c = [a_T, a_s, tilt rate limit dt]);
    2. produced thrust and the actuator wrench w[0] = w_act (:func:`rotor_wrench` into rotor,
       tf_c = [thrust_scale, sag_per_min, sag_floor, out: the factor] of :func:`thrust_factor` at t);
    3. world_mode 0: no world (w[1] = w_act). Otherwise R = R_world_body from q, the contact stage for
       the true state (q, body twist v; ps, ss, tip as there), and with world_mode 2 also the wrench
       stage with the n_ext external forces, w_ext, and w[1] = w_act + w_ext (world_mode 1: contact
       only; the caller finishes w_ext and w[1]). hit: any contact; nonzero: w_ext != 0 (mode 2)."""
    actuator_step(xs, act_c[0], act_c[1], act_c[2])
    tf = thrust_factor(t, tf_c[0], tf_c[1], tf_c[2])
    tf_c[3] = tf
    w_act, w_total = w[0], w[1]
    rotor_wrench(xs, tf, B2, rotor, w_act)
    if world_mode == 0:
        w_total[:] = w_act
        return 0
    rotation_from_q(q, R)
    vwx, vwy, vwz = body_point(R, v[0], v[1], v[2], 0.0, 0.0, 0.0)  # R v_body
    hit = contact_stage(q[0], q[1], q[2], R, vwx, vwy, vwz, v[3], v[4], v[5], pts, planes, boxes, cc, ps, ss, tip)
    if world_mode == 1:
        return 1 if hit else 0
    nonzero = wrench_stage(R, pts, ps, ext, n_ext, w_ext, 3)
    for i in range(6):
        w_total[i] = w_act[i] + w_ext[i] if nonzero else w_act[i]
    return (1 if hit else 0) + (2 if nonzero else 0)


# --- sensors -------------------------------------------------------------------------------------


@kernel
def measure_sample(row, std, z, out):
    """A delayed sample with noise: out (18,) = [p_world (3), v_world (3), R_world_body (9, row-major),
    omega_body (3)] from a sensor ring row, which is either a body sample [0, t, q (7), v_body (6)]
    (R from the quaternion, v_world = R v_body) or a world sample [1, t, p, v_world, R (9), omega].

    Noise: p + n_p, v + n_v, R exp(hat(n_R)), omega + n_w, n = std_k z (z: the standard normal draws,
    three per block with std > 0, in the order p, v, R, omega). exp is Rodrigues:
    I + a hat(n) + b hat(n)^2, a = sin(theta)/theta, b = (1 - cos(theta))/theta^2."""
    px, py, pz = row[2], row[3], row[4]
    if row[0] == 0.0:
        x, y, zq, w = row[5], row[6], row[7], row[8]
        bx, by, bz, ox, oy, oz = row[9], row[10], row[11], row[12], row[13], row[14]
        r0 = 1 - 2 * (y * y + zq * zq)
        r1 = 2 * (x * y - zq * w)
        r2 = 2 * (x * zq + y * w)
        r3 = 2 * (x * y + zq * w)
        r4 = 1 - 2 * (x * x + zq * zq)
        r5 = 2 * (y * zq - x * w)
        r6 = 2 * (x * zq - y * w)
        r7 = 2 * (y * zq + x * w)
        r8 = 1 - 2 * (x * x + y * y)
        vx = r0 * bx + r1 * by + r2 * bz
        vy = r3 * bx + r4 * by + r5 * bz
        vz = r6 * bx + r7 * by + r8 * bz
    else:
        vx, vy, vz = row[5], row[6], row[7]
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = row[8], row[9], row[10], row[11], row[12], row[13], row[14], \
            row[15], row[16]
        ox, oy, oz = row[17], row[18], row[19]
    sp, sv, sa, sg = std[0], std[1], std[2], std[3]
    k = 0
    if sp > 0.0:
        px, py, pz = px + sp * z[0], py + sp * z[1], pz + sp * z[2]
        k = 3
    if sv > 0.0:
        vx, vy, vz = vx + sv * z[k], vy + sv * z[k + 1], vz + sv * z[k + 2]
        k += 3
    if sa > 0.0:
        ax, ay, az = sa * z[k], sa * z[k + 1], sa * z[k + 2]
        theta = math.sqrt(ax * ax + ay * ay + az * az)
        if theta < 1e-9:
            a, b = 1.0, 0.5
        else:
            a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta**2
        xx, yy, zz, xy, xz, yz = ax * ax, ay * ay, az * az, ax * ay, ax * az, ay * az  # hat^2 = n n^T - |n|^2 I
        e0, e1, e2 = 1.0 - b * (yy + zz), -a * az + b * xy, a * ay + b * xz
        e3, e4, e5 = a * az + b * xy, 1.0 - b * (xx + zz), -a * ax + b * yz
        e6, e7, e8 = -a * ay + b * xz, a * ax + b * yz, 1.0 - b * (xx + yy)
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = (
            r0 * e0 + r1 * e3 + r2 * e6, r0 * e1 + r1 * e4 + r2 * e7, r0 * e2 + r1 * e5 + r2 * e8,
            r3 * e0 + r4 * e3 + r5 * e6, r3 * e1 + r4 * e4 + r5 * e7, r3 * e2 + r4 * e5 + r5 * e8,
            r6 * e0 + r7 * e3 + r8 * e6, r6 * e1 + r7 * e4 + r8 * e7, r6 * e2 + r7 * e5 + r8 * e8)
        k += 3
    if sg > 0.0:
        ox, oy, oz = ox + sg * z[k], oy + sg * z[k + 1], oz + sg * z[k + 2]
    out[0], out[1], out[2] = px, py, pz
    out[3], out[4], out[5] = vx, vy, vz
    out[6], out[7], out[8] = r0, r1, r2
    out[9], out[10], out[11] = r3, r4, r5
    out[12], out[13], out[14] = r6, r7, r8
    out[15], out[16], out[17] = ox, oy, oz
