"""Simulated leader arm implementing ``teleop.protocols.MasterDevice``.

Physics per step (semi-implicit Euler at dt, default 1 kHz):
    tau_app = clip(tau_cmd, -tau_max, tau_max)                (clips counted)
    tau_ext = J_ee^T(q) w_hand   (J in LOCAL_WORLD_ALIGNED, w from the operator-hand model)
    tau_f   = -b dq - f_c tanh(dq / eps)                         (regularised Coulomb + viscous)
    ddq     = aba(q, dq, tau_app + tau_f + tau_ext)               (pinocchio forward dynamics)
    dq += dt ddq;  q += dt dq;  joint limits are inelastic stops.
Measurements: q quantised to the encoder resolution plus seeded Gaussian noise; dq with seeded
noise (optionally quantised); tau is the applied (clipped) torque, as Dynamixel-class servos report.
``truth()`` is for metrics only: no control code may read it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from math import tanh

import numpy as np
import pinocchio as pin

from master_station.arm_model import ArmModel, ArmModelParams
from teleop.config import doc
from teleop.protocols import JointState

from .operator import OperatorHand

_any, _all = np.logical_or.reduce, np.logical_and.reduce  # ndarray.any/all add a Python wrapper


@dataclass(frozen=True)
class MasterArmSimParams:
    dt: float = field(default=0.001, metadata=doc("physics step [s]"))
    arm: ArmModelParams = field(default_factory=ArmModelParams)
    q0: tuple[float, ...] = field(default=(), metadata=doc("initial joint angles; empty = neutral posture [rad]"))
    friction_viscous: tuple[float, ...] = field(default=(0.02,) * 7, metadata=doc("viscous friction [N m s/rad]"))
    friction_coulomb: tuple[float, ...] = field(default=(0.01,) * 7, metadata=doc("Coulomb friction [N m]"))
    friction_eps: float = field(default=0.02, metadata=doc("tanh regularisation speed [rad/s]"))
    encoder_counts: int = field(default=4096, metadata=doc("encoder counts per revolution; 0 = no quantisation"))
    q_noise: float = field(default=0.0, metadata=doc("position noise std [rad]"))
    dq_noise: float = field(default=0.005, metadata=doc("velocity noise std [rad/s]"))
    dq_resolution: float = field(default=0.0, metadata=doc("velocity quantum (Dynamixel: 0.024); 0 = off [rad/s]"))
    seed: int = field(default=0, metadata=doc("noise seed (same seed -> same trajectory)"))


class MasterArmSim:
    """Torque-controlled 7-DoF leader arm in simulation (MasterDevice protocol + ``step``)."""

    def __init__(self, params: MasterArmSimParams | None = None, hand: OperatorHand | None = None) -> None:
        self.params = pr = params or MasterArmSimParams()
        self.arm = ArmModel(pr.arm)
        self.model, self.data = self.arm.model, self.arm.data
        n = self.arm.nv
        self.hand = hand or OperatorHand.none()
        self.rng = np.random.default_rng(pr.seed)
        self.q = np.array(pr.q0 if pr.q0 else pr.arm.q_neutral, dtype=float)
        self.dq = np.zeros(n)
        self.t = 0.0
        self.tau_cmd = np.zeros(n)
        self.tau_app = np.zeros(n)  # applied (clipped) torque [N m]
        self.tau_ext = np.zeros(n)  # J^T w_hand [N m]
        self.w_hand = np.zeros(6)  # hand wrench at the handle, W-aligned [N, N m]
        self.tau_max = self.arm.tau_max.copy()
        self.b = np.asarray(pr.friction_viscous, dtype=float)
        self.fc = np.asarray(pr.friction_coulomb, dtype=float)
        self.clip_count = 0  # steps in which at least one joint torque was clipped
        self.healthy, self.fault = True, ""
        self._q_res = 2.0 * np.pi / pr.encoder_counts if pr.encoder_counts > 0 else 0.0
        self._tau = np.zeros(n)
        self._neg_tau_max = -self.tau_max
        self._neg_b_l, self._fc_l = (-self.b).tolist(), self.fc.tolist()
        self._lo, self._hi = self.arm.q_lower.tolist(), self.arm.q_upper.tolist()

    # ---- MasterDevice -----------------------------------------------------------------------
    def read_state(self) -> JointState:
        pr, n = self.params, self.arm.nv
        if pr.q_noise > 0:
            q = self.rng.standard_normal(n)
            q *= pr.q_noise
            q += self.q
            if self._q_res > 0:
                q /= self._q_res
        elif self._q_res > 0:
            q = self.q / self._q_res
        else:
            q = self.q.copy()
        if self._q_res > 0:
            np.rint(q, out=q)  # = np.round (half to even)
            q *= self._q_res
        if pr.dq_noise > 0:
            dq = self.rng.standard_normal(n)
            dq *= pr.dq_noise
            dq += self.dq
        else:
            dq = self.dq.copy()
        if pr.dq_resolution > 0:
            dq /= pr.dq_resolution
            np.rint(dq, out=dq)
            dq *= pr.dq_resolution
        return JointState(t=self.t, q=q, dq=dq, tau=self.tau_app.copy(), healthy=self.healthy, fault=self.fault)

    def write_torque(self, tau: np.ndarray) -> None:
        tau = np.asarray(tau, dtype=float)
        # a sum is finite iff every element is, unless huge finite values overflow: then check one by one
        if tau.shape != self.tau_cmd.shape or not (math.isfinite(sum(tau.tolist())) or _all(np.isfinite(tau))):
            self.tau_cmd[:] = 0.0  # malformed command: zero torque (never raises)
            return
        self.tau_cmd[:] = tau

    def safe_stop(self) -> None:
        self.tau_cmd[:] = 0.0

    def close(self) -> None:
        self.safe_stop()

    def inject_fault(self, reason: str = "injected fault") -> None:
        self.healthy, self.fault = False, reason

    # ---- physics ---------------------------------------------------------------------------
    def step(self, dt: float | None = None) -> None:
        """One physics step; the joint torque sum is fused on Python floats (same operations and order as
        the array form: on 7-vectors a chain of numpy calls costs more than its arithmetic)."""
        dt = self.params.dt if dt is None else dt
        m, d, arm = self.model, self.data, self.arm
        q, dq, tau_app, tau_cmd = self.q, self.dq, self.tau_app, self.tau_cmd
        np.maximum(tau_cmd, self._neg_tau_max, out=tau_app)  # = np.clip(tau_cmd, -tau_max, tau_max)
        np.minimum(tau_app, self.tau_max, out=tau_app)
        if _any(tau_app != tau_cmd):
            self.clip_count += 1
        arm.update_kinematics(q)
        J = arm.J
        # handle twist [v; omega] = J dq, W-aligned -> hand wrench -> tau_ext = J^T w
        self.w_hand[:] = self.hand.wrench_values(self.t, arm.p_ee, arm.R_ee, np.dot(J, dq).tolist())
        tau_ext = self.tau_ext
        np.dot(self.w_hand, J, out=tau_ext)
        # tau_f = -b dq - f_c tanh(dq / eps), summed as (tau_app + tau_f) + tau_ext
        eps = self.params.friction_eps
        tau = self._tau
        tau[:] = [ta + (nb * v - tanh(v / eps) * fc) + te for ta, nb, v, fc, te in zip(
            tau_app.tolist(), self._neg_b_l, dq.tolist(), self._fc_l, tau_ext.tolist(), strict=True)]
        ddq = pin.aba(m, d, q, dq, tau)
        ddq *= dt
        dq += ddq  # semi-implicit Euler
        np.multiply(dq, dt, out=tau)
        q += tau
        hit = False
        for x, lo, hi in zip(q.tolist(), self._lo, self._hi, strict=True):
            if x < lo or x > hi:
                hit = True
                break
        if hit:  # joint stops: inelastic
            lo, hi = arm.q_lower, arm.q_upper
            mask = (q < lo) | (q > hi)
            np.clip(q, lo, hi, out=q)
            dq[mask] = 0.0
        self.t += dt

    def truth(self) -> dict[str, np.ndarray | float]:
        """Ground truth for metrics/tests only."""
        p, R = self.arm.fk(self.q)
        return {
            "t": self.t,
            "q": self.q.copy(),
            "dq": self.dq.copy(),
            "p_handle": p,
            "R_handle": R,
            "w_hand": self.w_hand.copy(),
            "tau_ext": self.tau_ext.copy(),
            "tau_applied": self.tau_app.copy(),
        }
