"""AerialCore: one 200 Hz control period of the aerial station, as a pure numerical core.

    interaction filter (eq. 13-21) -> controller at the current desired state (w0, G; A_i, b_i, T_i)
    -> nominal jerk (eq. 22-23) -> saturation filter (eq. 24-28) -> feedback (eq. 29-31 | DOB | none)
    -> integrate T_d, xi_d, dxi_d -> command w = w0 + G dxi_d (eq. 2) -> allocation (eq. 3)

The command wrench reuses w0 and G from this period's controller evaluation, so the thrust change the
saturation filter reasoned about (dT_i = dt A_i jerk) is exactly the one commanded.

Command convention: ``xi_c = [v_c (W); Omega_c (desired body frame)]``, as in the paper; stations
holding a world-frame angular rate use :meth:`AerialCore.twist_world_to_core`.
Not engaged -> xi_c := 0, zero feedback (the desired pose is held); a rising edge of ``engaged``
re-anchors the desired pose at the measured pose (:meth:`reset`). Non-finite inputs -> the previous
actuator command (or hover at level attitude before the first good period), zero feedback,
``diag.input_ok = False``; no state advances. A failed QP is flagged in ``diag`` (see the filters).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from aerial_station.allocation import Allocation
from aerial_station.controller import Controller
from aerial_station.dob import WrenchObserver
from aerial_station.feedback import FeedbackFilter, FeedbackWrench
from aerial_station.interaction_filter import InteractionFilter
from aerial_station.params import AerialCoreParams
from aerial_station.reference import DesiredState
from aerial_station.saturation_filter import SaturationFilter
from aerial_station.vehicle import VehicleParams
from teleop.lie import GRAVITY


@dataclass
class Diagnostics:
    input_ok: bool = True  # False: non-finite input, previous command repeated
    engaged: bool = False
    interaction_active: bool = False  # stage 1 modified xi_c
    saturation_active: bool = False  # stage 2 modified jerk_nom
    interaction_feasible: bool = True
    saturation_feasible: bool = True
    interaction_status: str = "ok"
    saturation_status: str = "ok"
    slack: np.ndarray = field(default_factory=lambda: np.zeros(7))  # delta* of stage 1
    thrust_margin: float = 0.0  # T_max - max_i ||T_i|| before clipping [N]
    e_p: np.ndarray = field(default_factory=lambda: np.zeros(3))  # p - p_d (W) [m]
    e_R: np.ndarray = field(default_factory=lambda: np.zeros(3))  # attitude error (B1)


@dataclass
class CoreOutput:
    thrust: np.ndarray  # rotor thrust magnitudes (n_r,) [N]
    tilt: np.ndarray  # arm tilt angles (n_r,) [rad]
    wrench_body: np.ndarray  # commanded wrench [f_B1; tau_B1]
    feedback_body: np.ndarray  # selected feedback wrench (filter | dob | none), B1
    feedback_world: np.ndarray  # selected feedback wrench, W (send this to the master)
    filter_feedback: FeedbackWrench  # eq. (29-31) parts, B1 and W (always computed)
    diag: Diagnostics


class AerialCore:
    def __init__(self, vehicle: VehicleParams, params: AerialCoreParams | None = None):
        self.params = p = params or AerialCoreParams()
        self.vehicle = vehicle
        self.dt = p.dt
        self.alloc = Allocation(vehicle)
        self.ctrl = Controller(vehicle, p.controller)
        self.inter = InteractionFilter(dataclasses.replace(p.interaction, solver=p.solver))
        sat_params = dataclasses.replace(p.saturation, solver=p.solver, dt=p.dt)
        self.sat = SaturationFilter(sat_params, vehicle.n_rotors)
        self._T_max_filter = vehicle.T_max - sat_params.T_margin  # threshold with safety margin (Sec. V.F)
        if self._T_max_filter <= 0:
            raise ValueError("saturation.T_margin must be smaller than the vehicle's T_max")
        self.fb = FeedbackFilter(p.feedback_gains)
        self.dob = WrenchObserver(vehicle, p.dob)
        self.desired = DesiredState()
        n = vehicle.n_rotors
        # B^+ [G | w0 | w] in one matmul: columns [A_i (eq. 4) | b_i | T_i], as (n_r, 2, .) views
        self._ABT = np.zeros((2 * n, 8))
        self.A = self._ABT[:, :6].reshape(n, 2, 6)
        self.b = self._ABT[:, 6].reshape(n, 2)
        self.T = self._ABT[:, 7].reshape(n, 2)
        self.jerk_nom = np.zeros(6)
        self._fallback_jerk = np.zeros(6)
        self._xi_c = np.zeros(6)
        self._w_cmd = np.zeros(6)
        self._w_applied = np.zeros(6)
        # views of the controller's errors and of stage 1's slack
        self.diag = Diagnostics(e_p=self.ctrl.e_p, e_R=self.ctrl.e_R, slack=self.inter.slack)
        hover = self.alloc.wrench_to_rotors(np.array([0.0, 0.0, vehicle.mass * GRAVITY, 0.0, 0.0, 0.0]))
        self._thrust_tilt = np.array(hover)  # rows: thrust, tilt (one write per period)
        self.out = CoreOutput(
            thrust=self._thrust_tilt[0], tilt=self._thrust_tilt[1], wrench_body=np.zeros(6),
            feedback_body=np.zeros(6), feedback_world=np.zeros(6), filter_feedback=self.fb.out,
            diag=self.diag,
        )
        self._anchored = False
        self._engaged_prev = False

    # -- state -------------------------------------------------------------------------------------
    def reset(self, p, R: np.ndarray | None = None) -> None:
        """Re-anchor the desired pose at the measured pose; zero desired twist/accel and integrals.

        ``reset(p, R)`` or ``reset(state)`` with a ``teleop.protocols.VehicleState``-like object
        (``p_world``, ``R_world_body``)."""
        if R is None:
            p, R = np.asarray(p.p_world, dtype=float), np.asarray(p.R_world_body, dtype=float)
        self.desired.reset(p, R)
        self.ctrl.reset()
        self.dob.reset()
        self._w_applied[:] = 0.0
        self._w_applied[2] = self.vehicle.mass * GRAVITY * R[2, 2]
        self._anchored = True

    def anchor(self, p: np.ndarray, R: np.ndarray) -> None:
        """Re-anchor the desired pose at the measured pose (zero desired twist/accel), keeping the
        controller's integral terms and the DOB (a re-engage while we are flying the vehicle)."""
        self.desired.reset(p, R)

    def twist_world_to_core(self, xi_world: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """[v (W); omega (W)] -> [v (W); R_d^T omega] (the paper's Omega_c in the desired frame)."""
        out = np.empty(6) if out is None else out
        out[:3] = xi_world[:3]
        out[3:] = self.desired.R_d.T @ xi_world[3:]
        return out

    # -- one period --------------------------------------------------------------------------------
    def step(self, p, v, R, omega, xi_c, engaged: bool = True) -> CoreOutput:
        d, o = self.diag, self.out
        s = sum(p.tolist()) + sum(v.tolist()) + sum(R.ravel().tolist()) + sum(omega.tolist())
        if not math.isfinite(s + sum(xi_c.tolist())):  # NaN/inf anywhere (or overflow) -> reject
            return self._reject()
        d.input_ok = True
        if not self._anchored:
            self.reset(p, R)
        elif engaged and not self._engaged_prev:  # fresh engage: re-anchor the desired pose only; the
            self.anchor(p, R)  # integrals carry the model mismatch, zeroing them makes the vehicle sag
        self._engaged_prev = d.engaged = bool(engaged)
        if engaged:
            self._xi_c[:] = xi_c
        else:
            self._xi_c[:] = 0.0
        xi_c = self._xi_c
        ds, prm = self.desired, self.params

        # stage 1: interaction filter (eq. 13-21)
        if prm.interaction_filter_enabled:
            r1 = self.inter.solve(xi_c, p, v, R, omega, ds.p_d, ds.R_d)
            xi_1 = r1.xi
            d.interaction_active, d.interaction_feasible = r1.active, r1.feasible
            d.interaction_status = r1.status
            if d.slack is not r1.slack:
                d.slack[:] = r1.slack
        else:
            xi_1 = xi_c
            d.interaction_active, d.interaction_feasible, d.interaction_status = False, True, "disabled"
            d.slack[:] = 0.0

        # controller at the current desired state: w0, G (eq. 2) and A_i, b_i (eq. 4), T_i = A_i dxi_e + b_i
        xd, dxd = ds.xi_d, ds.dxi_d
        self.ctrl.compute(p, v, R, omega, ds.p_d, xd[:3], ds.R_d, xd[3:], dxd[:3], dxd[3:])
        G, w0 = self.ctrl.G, self.ctrl.w0
        np.matmul(self.alloc.B_pinv, self.ctrl.Gw, out=self._ABT)

        # stage 2: saturation filter (eq. 22-28); nominal jerk (eq. 22-23) as in nominal_jerk()
        sp = prm.saturation
        c1, c2 = sp.T_c1, sp.T_c2
        self.jerk_nom[:] = [((a - e) / c1 - de) / c2
                            for a, e, de in zip(xi_1.tolist(), xd.tolist(), dxd.tolist(), strict=True)]
        if prm.saturation_filter_enabled:
            r2 = self.sat.solve(self.jerk_nom, self.A, self.T, self._T_max_filter)
            jerk_2 = r2.jerk
            if not r2.feasible:  # fallback: desired accel -> 0 (zero jerk if that is not finite)
                np.divide(dxd, -c2, out=self._fallback_jerk)
                if np.all(np.isfinite(self._fallback_jerk)):
                    jerk_2[:] = self._fallback_jerk
            d.saturation_active, d.saturation_feasible = r2.active, r2.feasible
            d.saturation_status = r2.status
        else:
            jerk_2 = self.jerk_nom
            d.saturation_active, d.saturation_feasible, d.saturation_status = False, True, "disabled"

        # feedback (eq. 29-31), computed before the desired state moves
        fb = self.fb.compute(G, R, xi_1, xi_c, jerk_2, self.jerk_nom)
        self.dob.update(v, R, omega, self._w_applied, self.dt) if prm.feedback == "dob" else None
        if not engaged or prm.feedback == "none":
            o.feedback_body[:] = 0.0
            o.feedback_world[:] = 0.0
        elif prm.feedback == "filter":
            o.feedback_body[:] = fb.total_body
            o.feedback_world[:] = fb.total_world
        else:
            o.feedback_body[:] = self.dob.feedback_body
            o.feedback_world[:] = self.dob.feedback_world

        # integrate the desired state, then command w = w0 + G dxi_d (eq. 2) and allocate (eq. 3)
        ds.step(jerk_2, self.dt)
        w_cmd = self._w_cmd
        np.matmul(G, ds.dxi_d, out=w_cmd)
        w_cmd += w0
        self.ctrl.integrate(self.dt)
        pl = (self.alloc.B_pinv @ w_cmd).tolist()
        if not math.isfinite(sum(pl)):  # overflow / NaN reaching the allocation
            return self._reject()
        thrust = [math.hypot(pl[k], pl[k + 1]) for k in range(0, len(pl), 2)]
        T_max, T_min = self.vehicle.T_max, self.vehicle.T_min
        d.thrust_margin = T_max - max(thrust)
        if prm.clip_thrust:
            thrust = [T_max if x > T_max else (T_min if x < T_min else x) for x in thrust]
        self._thrust_tilt[:] = (thrust, [math.atan2(pl[k + 1], pl[k]) for k in range(0, len(pl), 2)])
        o.wrench_body[:] = w_cmd
        self._w_applied[:] = w_cmd
        return o

    def _reject(self) -> CoreOutput:
        """Non-finite input or output: repeat the last actuator command, zero feedback, flag it."""
        o = self.out
        self.diag.input_ok = False
        o.feedback_body[:] = 0.0
        o.feedback_world[:] = 0.0
        self.fb.out.zero()
        return o
