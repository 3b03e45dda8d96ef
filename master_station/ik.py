"""Iterative damped-least-squares IK with null-space projection (paper Section III-C).

One iteration at q (J in LOCAL_WORLD_ALIGNED, error in O):
    e   = [p_des - p(q); R(q) log(R(q)^T R_des)]                      (pose error, world-aligned)
    J#  = J^T (J J^T + lambda^2 I)^-1                                   (damped pseudo-inverse)
    z   = k_post (q_comfort - q) + k_lim grad(joint-limit barrier)       (secondary task)
    dq  = J# (k e) + (I - J# J) z,  ||dq||_inf <= max_step
    q  <- clip(q + dq, q_lower + margin, q_upper - margin)
The limit barrier pushes joints out of the margin band near each limit; the final clip guarantees
the joint limits on unreachable targets (the iteration then settles at the closest feasible pose
in the DLS sense). At run time the master core does ``iters_per_step`` iterations per device
period warm-started from the previous solution; ``solve`` iterates to convergence (tests, homing).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from teleop.config import doc

from .arm_model import ArmModel
from .linalg import spd_solve

_max, _min = np.maximum.reduce, np.minimum.reduce


@dataclass(frozen=True)
class IKParams:
    damping: float = field(default=0.02, metadata=doc("lambda of the damped least squares [-]"))
    gain: float = field(default=1.0, metadata=doc("task gain k per iteration (1 = full Newton step) [-]"))
    max_step: float = field(default=0.2, metadata=doc("max joint change per iteration [rad]"))
    posture_gain: float = field(default=0.05, metadata=doc("k_post, pull towards the comfortable posture [-]"))
    limit_margin: float = field(default=0.15, metadata=doc("band inside each joint limit where avoidance acts [rad]"))
    limit_gain: float = field(default=0.5, metadata=doc("k_lim, push out of the margin band [-]"))
    iters_per_step: int = field(default=1, metadata=doc("IK iterations per device period (warm-started)"))
    max_iters: int = field(default=200, metadata=doc("iteration cap of solve()"))
    tol_pos: float = field(default=2e-4, metadata=doc("convergence tolerance on position [m]"))
    tol_rot: float = field(default=2e-3, metadata=doc("convergence tolerance on rotation [rad]"))


class DlsIK:
    """Damped-least-squares IK on an ArmModel (uses its own model data via ``update_kinematics``)."""

    def __init__(self, model: ArmModel, params: IKParams, q_comfort: np.ndarray | None = None) -> None:
        n = model.nv
        self.model, self.params = model, params
        self.q_comfort = np.array(model.q_neutral if q_comfort is None else q_comfort, dtype=float)
        m = params.limit_margin
        self.lo = model.q_lower + 1e-3  # hard clip, just inside the URDF limits
        self.hi = model.q_upper - 1e-3
        self.lo_band = model.q_lower + m
        self.hi_band = model.q_upper - m
        self.q = self.q_comfort.copy()  # current solution [rad]
        self.err = np.zeros(6)  # last pose error [m, rad]
        self._err_p, self._err_r = self.err[:3], self.err[3:]  # views, made once
        self._A = np.zeros((6, 6))
        self._lam2 = params.damping**2 * np.eye(6)
        self._z = np.zeros(n)
        self._t = np.zeros(n)
        self._dq = np.zeros(n)
        self._b = np.zeros(6)
        self._X = np.eye(3)
        self._band_ok = bool(np.all(self.lo_band <= self.hi_band))  # the clip form of the barrier holds
        self._lo_band, self._hi_band = self.lo_band.tolist(), self.hi_band.tolist()

    def pose_error(self, p_des: np.ndarray, R_des: np.ndarray) -> np.ndarray:
        """e at the model's current kinematics (update_kinematics must have run)."""
        m, err = self.model, self.err
        R = m.R_ee
        np.subtract(p_des, m.p_ee, out=self._err_p)
        np.dot(R.T, R_des, out=self._X)
        np.dot(R, pin.log3(self._X), out=self._err_r)
        return err

    def iterate(self, p_des: np.ndarray, R_des: np.ndarray) -> np.ndarray:
        """One DLS + null-space iteration from self.q; returns the updated self.q.

        dq = J# (k e) + (I - J# J) z is evaluated as J^T x + z with (J J^T + lambda^2 I) x = k e - J z:
        one 6x6 SPD solve with a vector right-hand side instead of forming J# (6 x n)."""
        pr, m, q = self.params, self.model, self.q
        m.update_kinematics(q)
        e = self.pose_error(p_des, R_des)
        J = m.J
        A = self._A
        np.dot(J, J.T, out=A)
        A += self._lam2
        z, t = self._z, self._t
        np.subtract(self.q_comfort, q, out=z)
        z *= pr.posture_gain
        # joint-limit barrier max(lo_band - q, 0) - max(q - hi_band, 0): exactly zero unless a joint is
        # inside a margin band (the usual case, checked on floats), then == clip(q, lo_band, hi_band) - q
        if any(x < lo or x > hi for x, lo, hi in zip(q.tolist(), self._lo_band, self._hi_band, strict=True)):
            if self._band_ok:
                np.maximum(q, self.lo_band, out=t)
                np.minimum(t, self.hi_band, out=t)
                t -= q
            else:
                t[:] = np.maximum(self.lo_band - q, 0.0) - np.maximum(q - self.hi_band, 0.0)
            t *= pr.limit_gain
            z += t
        b = self._b
        np.dot(J, z, out=b)
        np.subtract(e if pr.gain == 1.0 else pr.gain * e, b, out=b)
        dq = self._dq
        np.dot(spd_solve(A, b), J, out=dq)  # J^T x
        dq += z
        peak = max(_max(dq), -_min(dq))  # = max |dq_i| (ufunc reduces: no ndarray-method wrapper)
        if peak > pr.max_step:
            dq *= pr.max_step / peak
        q += dq
        np.minimum(q, self.hi, out=q)  # joint limits (clip without np.clip's wrapper cost)
        np.maximum(q, self.lo, out=q)
        return q

    def reset(self, q: np.ndarray) -> None:
        self.q[:] = np.clip(q, self.lo, self.hi)

    def solve(self, p_des: np.ndarray, R_des: np.ndarray, q_init: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
        """Iterate to convergence (or max_iters); returns (q copy, converged)."""
        if q_init is not None:
            self.reset(q_init)
        pr = self.params
        for _ in range(pr.max_iters):
            self.iterate(p_des, R_des)
            self.model.update_kinematics(self.q)
            e = self.pose_error(p_des, R_des)
            if np.linalg.norm(e[:3]) < pr.tol_pos and np.linalg.norm(e[3:]) < pr.tol_rot:
                return self.q.copy(), True
        return self.q.copy(), False
