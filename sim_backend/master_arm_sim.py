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

import numpy as np
import pinocchio as pin

from master_station.arm_model import ArmModel, ArmModelParams
from teleop.config import doc
from teleop.jit import kernel
from teleop.protocols import JointState

from .operator import OperatorHand, hand_wrench

_all = np.logical_and.reduce  # ndarray.all adds a Python wrapper
_F64 = np.dtype(np.float64)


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


@kernel
def arm_forces(code, hand_num, p_ee, R_ee, J, par, st):
    """Joint torque of one step (see the module docstring), into st's tau:
        tau_app = clip(tau_cmd, -tau_max, tau_max),  twist = J dq,  w_hand = hand(twist),
        tau_ext = J^T w_hand,  tau = (tau_app + tau_f) + tau_ext,  tau_f = -b dq - f_c tanh(dq / eps).
    Returns True when a torque was clipped."""
    n = J.shape[1]
    tau_max, neg_b, fc, eps = par[0:n], par[n:2 * n], par[2 * n:3 * n], par[3 * n]
    dq, tau_cmd, tau_app = st[n:2 * n], st[2 * n:3 * n], st[3 * n:4 * n]
    tau_ext, w_hand = st[4 * n:5 * n], st[5 * n:5 * n + 6]
    tau, twist = st[5 * n + 6:6 * n + 6], st[6 * n + 6:6 * n + 12]
    clipped = False
    for i in range(n):
        x = min(max(tau_cmd[i], -tau_max[i]), tau_max[i])
        tau_app[i] = x
        if x != tau_cmd[i]:
            clipped = True
    for i in range(6):  # handle twist [v; omega] = J dq (W-aligned)
        s = 0.0
        for j in range(n):
            s += J[i, j] * dq[j]
        twist[i] = s
    hand_wrench(code, hand_num, p_ee, R_ee, twist, w_hand)
    for j in range(n):
        s = 0.0
        for i in range(6):
            s += w_hand[i] * J[i, j]
        tau_ext[j] = s
        v = dq[j]
        tau[j] = tau_app[j] + (neg_b[j] * v - math.tanh(v / eps) * fc[j]) + s
    return clipped


@kernel
def arm_integrate(ddq, dt, par, st):
    """Semi-implicit Euler dq += dt ddq, q += dt dq; joints past a limit stop there with dq = 0 (inelastic)."""
    n = ddq.shape[0]
    lo, hi = par[3 * n + 1:4 * n + 1], par[4 * n + 1:5 * n + 1]
    q, dq = st[0:n], st[n:2 * n]
    for i in range(n):
        v = dq[i] + ddq[i] * dt
        x = q[i] + v * dt
        if x < lo[i] or x > hi[i]:
            x = lo[i] if x < lo[i] else hi[i]
            v = 0.0
        q[i] = x
        dq[i] = v


@kernel
def arm_measure(st, noise_q, noise_dq, q_noise, q_res, dq_noise, dq_res, q_out, dq_out, tau_out):
    """Measured state: q + noise (std q_noise) quantised to q_res, dq + noise (std dq_noise) quantised to
    dq_res (0: off; round half to even), tau = the applied torque. noise_*: standard normal draws."""
    n = q_out.shape[0]
    q, dq, tau_app = st[0:n], st[n:2 * n], st[3 * n:4 * n]
    for i in range(n):
        x = noise_q[i] * q_noise + q[i] if q_noise > 0.0 else q[i]
        if q_res > 0.0:
            x = np.rint(x / q_res) * q_res
        q_out[i] = x
        v = noise_dq[i] * dq_noise + dq[i] if dq_noise > 0.0 else dq[i]
        if dq_res > 0.0:
            v = np.rint(v / dq_res) * dq_res
        dq_out[i] = v
        tau_out[i] = tau_app[i]


@kernel
def copy_if_finite(tau, tau_cmd):
    """tau_cmd = tau if every element is finite, else 0 (a malformed command means zero torque)."""
    n = tau.shape[0]
    ok = True
    for i in range(n):
        if not math.isfinite(tau[i]):
            ok = False
    for i in range(n):
        tau_cmd[i] = tau[i] if ok else 0.0


class MasterArmSim:
    """Torque-controlled 7-DoF leader arm in simulation (MasterDevice protocol + ``step``).

    The per-step arithmetic is in the kernels above; pinocchio does the kinematics (J, handle pose) and the
    forward dynamics (aba). The state arrays (q, dq, tau_cmd, tau_app, tau_ext, w_hand) are views of one
    buffer: write them in place, never rebind them."""

    def __init__(self, params: MasterArmSimParams | None = None, hand: OperatorHand | None = None) -> None:
        self.params = pr = params or MasterArmSimParams()
        self.arm = ArmModel(pr.arm)
        self.model, self.data = self.arm.model, self.arm.data
        n = self.arm.nv
        self.hand = hand or OperatorHand.none()
        self.rng = np.random.default_rng(pr.seed)
        st = self._st = np.zeros(6 * n + 12)  # [q, dq, tau_cmd, tau_app, tau_ext, w_hand(6), tau, twist(6)]
        self.q = st[0:n]
        self.q[:] = np.asarray(pr.q0 if pr.q0 else pr.arm.q_neutral, dtype=float)
        self.dq = st[n:2 * n]
        self.t = 0.0
        self.tau_cmd = st[2 * n:3 * n]
        self.tau_app = st[3 * n:4 * n]  # applied (clipped) torque [N m]
        self.tau_ext = st[4 * n:5 * n]  # J^T w_hand [N m]
        self.w_hand = st[5 * n:5 * n + 6]  # hand wrench at the handle, W-aligned [N, N m]
        self._tau = st[5 * n + 6:6 * n + 6]
        par = self._par = np.zeros(5 * n + 1)  # [tau_max, -b, f_c, eps, q_lower, q_upper]
        self.tau_max = par[0:n]
        self.tau_max[:] = self.arm.tau_max
        par[n:2 * n] = -np.asarray(pr.friction_viscous, dtype=float)
        par[2 * n:3 * n] = pr.friction_coulomb
        par[3 * n] = pr.friction_eps
        par[3 * n + 1:4 * n + 1] = self.arm.q_lower
        par[4 * n + 1:5 * n + 1] = self.arm.q_upper
        self.b = np.asarray(pr.friction_viscous, dtype=float)
        self.fc = np.asarray(pr.friction_coulomb, dtype=float)
        self.clip_count = 0  # steps in which at least one joint torque was clipped
        self.healthy, self.fault = True, ""
        self._q_res = 2.0 * np.pi / pr.encoder_counts if pr.encoder_counts > 0 else 0.0
        self._noise_q, self._noise_dq = np.zeros(n), np.zeros(n)
        self._n = n
        self._shape = (n,)
        self._q_noise, self._dq_noise, self._dq_res = float(pr.q_noise), float(pr.dq_noise), float(pr.dq_resolution)
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load) the kernels with the 1 kHz path's argument types, on scratch copies."""
        arm, n, st = self.arm, self._n, self._st.copy()
        for code in range(4):
            arm_forces(code, self.hand._num.copy(), arm.p_ee, arm.R_ee, arm.J, self._par, st)
        arm_integrate(pin.aba(self.model, self.model.createData(), self.q, self.dq, self._tau), 1e-3, self._par, st)
        copy_if_finite(np.zeros(n), np.zeros(n))
        arm_measure(st, self._noise_q, self._noise_dq, 0.0, 0.0, 0.0, 0.0, np.empty(n), np.empty(n), np.empty(n))

    # ---- MasterDevice -----------------------------------------------------------------------
    def read_state(self) -> JointState:
        if self._q_noise > 0.0:  # the draws in the order and number of the plain-numpy form (same stream)
            self.rng.standard_normal(out=self._noise_q)
        if self._dq_noise > 0.0:
            self.rng.standard_normal(out=self._noise_dq)
        n = self._n
        q, dq, tau = np.empty(n), np.empty(n), np.empty(n)  # fresh arrays (the JointState keeps them)
        arm_measure(self._st, self._noise_q, self._noise_dq, self._q_noise, self._q_res, self._dq_noise,
                    self._dq_res, q, dq, tau)
        return JointState(t=self.t, q=q, dq=dq, tau=tau, healthy=self.healthy, fault=self.fault)

    def write_torque(self, tau: np.ndarray) -> None:
        if type(tau) is np.ndarray and tau.dtype == _F64 and tau.shape == self._shape and tau.flags.c_contiguous:
            copy_if_finite(tau, self.tau_cmd)  # (malformed: zero torque)
            return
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
        """One physics step: pinocchio kinematics -> hand script -> ``arm_forces`` -> pinocchio aba ->
        ``arm_integrate``."""
        dt = self.params.dt if dt is None else dt
        arm = self.arm
        q, dq = self.q, self.dq
        arm.update_kinematics(q)
        p_ee, R_ee = arm.p_ee, arm.R_ee
        hand = self.hand
        code = hand.prepare(self.t, p_ee, R_ee)
        if arm_forces(code, hand._num, p_ee, R_ee, arm.J, self._par, self._st):
            self.clip_count += 1
        arm_integrate(pin.aba(self.model, self.data, q, dq, self._tau), float(dt), self._par, self._st)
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
