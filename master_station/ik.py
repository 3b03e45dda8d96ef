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
        self._A = np.zeros((6, 6))
        self._lam2 = params.damping**2 * np.eye(6)
        self._z = np.zeros(n)

    def pose_error(self, p_des: np.ndarray, R_des: np.ndarray) -> np.ndarray:
        """e at the model's current kinematics (update_kinematics must have run)."""
        m = self.model
        self.err[:3] = p_des - m.p_ee
        self.err[3:] = m.R_ee @ pin.log3(m.R_ee.T @ R_des)
        return self.err

    def iterate(self, p_des: np.ndarray, R_des: np.ndarray) -> np.ndarray:
        """One DLS + null-space iteration from self.q; returns the updated self.q."""
        pr, m, q = self.params, self.model, self.q
        m.update_kinematics(q)
        e = self.pose_error(p_des, R_des)
        J = m.J
        np.dot(J, J.T, out=self._A)
        self._A += self._lam2
        Jpinv = spd_solve(self._A, J).T  # J^T (J J^T + lambda^2 I)^-1
        z = self._z
        np.subtract(self.q_comfort, q, out=z)
        z *= pr.posture_gain
        z += pr.limit_gain * (np.maximum(self.lo_band - q, 0.0) - np.maximum(q - self.hi_band, 0.0))
        dq = Jpinv @ (pr.gain * e - J @ z) + z  # = J# k e + (I - J# J) z
        peak = float(np.maximum.reduce(np.abs(dq)))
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
