"""Objects the tool-tip hook interacts with: a cart on a rail, a plug in a socket, a box to pick.

Each object exposes ``handle_world()`` (where the hook can capture it) and, while hooked,
``hooked_force(tip, v_tip, dt)``: the force on the tool tip in W [N] (it also advances the object).
The box, once hooked, becomes a rigid payload of the vehicle (see :class:`Box`).
"""

from __future__ import annotations

import numpy as np

from sim_backend.world_config import BoxConfig, CartConfig, HookConfig, PlugConfig

G = 9.81
E3 = np.array([0.0, 0.0, 1.0])


class Cart:
    """1-D cart along its rail; the hook spring pulls its handle."""

    def __init__(self, c: CartConfig, hook: HookConfig):
        self.c = c
        self.hook = hook
        self.u = np.asarray(c.rail_world, float) / np.linalg.norm(c.rail_world)
        self.h0 = np.asarray(c.handle_world, float)
        self.s = 0.0  # position along the rail from the start [m]
        self.sdot = 0.0  # speed along the rail [m/s]
        self.last_force = np.zeros(3)  # hook force on the cart [N], W

    def handle_world(self) -> np.ndarray:
        return self.h0 + self.s * self.u

    def hooked_force(self, tip: np.ndarray, v_tip: np.ndarray, dt: float) -> np.ndarray:
        k, d = self.hook.stiffness, self.hook.damping
        f_tip = -k * (tip - self.handle_world()) - d * (v_tip - self.sdot * self.u)
        self.last_force = -f_tip
        self._advance(float(self.last_force @ self.u), dt)
        return f_tip

    def free_step(self, dt: float) -> None:
        self.last_force = np.zeros(3)
        self._advance(0.0, dt)

    def _advance(self, f_rail: float, dt: float) -> None:
        c = self.c
        roll = c.rolling_friction * c.mass * G
        drive = f_rail - c.viscous * self.sdot
        if abs(self.sdot) < 1e-6 and abs(drive) <= roll:
            self.sdot = 0.0  # static: rolling resistance holds the cart
            return
        sign = np.sign(self.sdot) if abs(self.sdot) >= 1e-6 else np.sign(drive)
        acc = (drive - roll * sign) / c.mass
        new = self.sdot + acc * dt
        self.sdot = 0.0 if self.sdot != 0.0 and new * self.sdot < 0.0 else new  # friction cannot reverse
        self.s += self.sdot * dt
        lo, hi = c.travel
        if not lo <= self.s <= hi:
            self.s = min(max(self.s, lo), hi)
            self.sdot = 0.0


class Plug:
    """A plug held rigidly by its socket until the pull out of it (the hook's force on the plug along
    ``pull_axis_world``) exceeds ``break_force``; then carried. Pushes and side loads are taken by the
    socket."""

    def __init__(self, c: PlugConfig, hook: HookConfig):
        self.c = c
        self.hook = hook
        self.handle = np.asarray(c.handle_world, float).copy()
        axis = np.asarray(c.pull_axis_world, float)
        self.axis = axis / np.linalg.norm(axis)
        self.detached = False
        self.t_detach = float("nan")
        self.peak_force = 0.0  # largest pull out of the socket seen while seated [N]

    def handle_world(self) -> np.ndarray:
        return self.handle

    def hooked_force(self, tip: np.ndarray, v_tip: np.ndarray, dt: float) -> np.ndarray:
        if self.detached:
            self.handle[:] = tip
            return -self.c.mass * G * E3
        f_tip = -self.hook.stiffness * (tip - self.handle) - self.hook.damping * v_tip
        pull = -float(np.dot(f_tip, self.axis))  # the plug feels -f_tip; its component out of the socket
        self.peak_force = max(self.peak_force, pull)
        if pull > self.c.break_force:
            self.detached = True
            self.handle[:] = tip
            return -self.c.mass * G * E3
        return f_tip


class Box:
    """A box resting on a surface; hooked, it is a rigid payload at the tool tip.

    States: ``resting`` -> (hooked) ``attached`` -> (bottom clears the floor) ``lifted`` ->
    (rests on a surface for ``release_time``) ``resting`` again at its new place.
    """

    def __init__(self, c: BoxConfig):
        self.c = c
        self.center = np.asarray(c.center_world, float).copy()
        self.state = "resting"
        self.com_body = np.zeros(3)  # while attached: box CoM in B1 [m]
        self.bottom_body = np.zeros(3)  # while attached: bottom-centre contact point in B1 [m]
        self.inertia_body = np.zeros((3, 3))  # while attached: inertia about its CoM, B1 axes
        self._rest_time = 0.0
        a, b, h = c.size
        self._I_box = c.mass / 12.0 * np.diag([b * b + h * h, a * a + h * h, a * a + b * b])

    @property
    def attached(self) -> bool:
        return self.state != "resting"

    def handle_world(self) -> np.ndarray:
        return self.center + (0.5 * self.c.size[2] + self.c.handle_height) * E3

    def attach(self, p_world: np.ndarray, R_world_body: np.ndarray) -> None:
        Rt = R_world_body.T
        self.com_body = Rt @ (self.center - p_world)
        self.bottom_body = Rt @ (self.center - 0.5 * self.c.size[2] * E3 - p_world)
        self.inertia_body = Rt @ self._I_box @ R_world_body
        self.state = "attached"
        self._rest_time = 0.0

    def carried(self, p_world: np.ndarray, R_world_body: np.ndarray, bottom_gap: float,
                supported: bool, dt: float) -> bool:
        """Update while attached (bottom_gap: clearance of the bottom to the nearest plane).
        Returns True when the box is released (placed)."""
        self.center = p_world + R_world_body @ self.com_body
        if self.state == "attached" and bottom_gap > self.c.lift_clearance:
            self.state = "lifted"
        elif self.state == "lifted":
            self._rest_time = self._rest_time + dt if supported else 0.0
            if self._rest_time >= self.c.release_time:
                self.release()
                return True
        return False

    def release(self) -> None:
        self.state = "resting"
        self._rest_time = 0.0
