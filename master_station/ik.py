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
from .linalg import dls_buffer, dls_solve, spd_solve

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

    def __post_init__(self) -> None:
        if not (self.damping >= 0 and self.gain > 0 and self.max_step > 0 and self.posture_gain >= 0
                and self.limit_margin >= 0 and self.limit_gain >= 0 and self.iters_per_step >= 1
                and self.max_iters >= 1 and self.tol_pos > 0 and self.tol_rot > 0):
            raise ValueError("IK: need damping, posture/limit gains and margin >= 0; gain, max_step, "
                             "tolerances > 0; iteration counts >= 1")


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
        self.err = np.zeros(6)  # pose error of the last pose_error() / solve() call [m, rad]
        self._err_p, self._err_r = self.err[:3], self.err[3:]  # views, made once
        # [J; lambda I] and [k e; lambda z] of the stacked least-squares form (see iterate)
        self._aug = dls_buffer(6, n, params.damping) if params.damping > 0.0 else None
        self._rhs = np.zeros(6 + n)
        self._rhs_z = self._rhs[6:]  # lambda z (a view, made once)
        self._t = np.zeros(n)
        self._lam_k_post = params.damping * params.posture_gain
        self._lam_k_lim = params.damping * params.limit_gain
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

        dq = J# (k e) + (I - J# J) z with J# = J^T (J J^T + lambda^2 I)^-1 is, by the push-through identity
        J^T (J J^T + lambda^2 I)^-1 = (J^T J + lambda^2 I)^-1 J^T, the solution of
            (J^T J + lambda^2 I) dq = J^T (k e) + lambda^2 z,
        i.e. the least-squares solution of [J; lambda I] dq = [k e; lambda z]: one LAPACK call (QR) instead
        of forming J J^T, J z, the 6x6 solve and J^T x. The rotation error is evaluated as
        R log(R^T R_des) = log(R_des R^T)."""
        pr, m, q = self.params, self.model, self.q
        m.update_kinematics(q)
        if self._aug is None:  # lambda = 0: the 6x6 form (min-norm solution)
            return self._iterate_undamped(p_des, R_des)
        # rhs = [k e; lambda z]: z = k_post (q_comfort - q) + k_lim barrier(q), written scaled by lambda
        rhs, lz, t = self._rhs, self._rhs_z, self._t
        np.subtract(self.q_comfort, q, out=lz)
        lz *= self._lam_k_post
        # joint-limit barrier max(lo_band - q, 0) - max(q - hi_band, 0): exactly zero unless a joint is
        # inside a margin band (the usual case, checked on floats), then == clip(q, lo_band, hi_band) - q
        if any(x < lo or x > hi for x, lo, hi in zip(q.tolist(), self._lo_band, self._hi_band, strict=True)):
            if self._band_ok:
                np.maximum(q, self.lo_band, out=t)
                np.minimum(t, self.hi_band, out=t)
                t -= q
            else:
                t[:] = np.maximum(self.lo_band - q, 0.0) - np.maximum(q - self.hi_band, 0.0)
            t *= self._lam_k_lim
            lz += t
        px, py, pz = p_des.tolist()
        ax, ay, az = m.p_ee.tolist()
        rx, ry, rz = pin.log3(np.dot(R_des, m.R_ee.T)).tolist()
        g = pr.gain
        rhs[:6] = (g * (px - ax), g * (py - ay), g * (pz - az), g * rx, g * ry, g * rz)
        aug = self._aug
        aug[:6] = m.J
        return self._apply(q, dls_solve(aug, rhs))

    def _apply(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """q <- clip(q + dq, lo, hi) with ||dq||_inf <= max_step (dq may be scaled in place)."""
        ms = self.params.max_step
        peak = max(_max(dq), -_min(dq))  # = max |dq_i| (ufunc reduces: no ndarray-method wrapper)
        if peak > ms:
            dq *= ms / peak
        q += dq
        np.minimum(q, self.hi, out=q)  # joint limits (clip without np.clip's wrapper cost)
        np.maximum(q, self.lo, out=q)
        return q

    def _iterate_undamped(self, p_des: np.ndarray, R_des: np.ndarray) -> np.ndarray:
        """lambda = 0: dq = J^T x + z with (J J^T) x = k e - J z (the min-norm step)."""
        pr, m, q = self.params, self.model, self.q
        e = self.pose_error(p_des, R_des)
        J = m.J
        z = pr.posture_gain * (self.q_comfort - q)
        if self._band_ok:
            z += pr.limit_gain * (np.minimum(np.maximum(q, self.lo_band), self.hi_band) - q)
        else:
            z += pr.limit_gain * (np.maximum(self.lo_band - q, 0.0) - np.maximum(q - self.hi_band, 0.0))
        dq = np.dot(spd_solve(np.dot(J, J.T), pr.gain * e - np.dot(J, z)), J) + z
        return self._apply(q, dq)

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
