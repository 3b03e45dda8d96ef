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

from teleop.config import doc

from .arm_model import ArmModel
from .core_kernels import ik_iterate, ik_workspace_size
from .core_kernels import pose_error as pose_error_kernel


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
    """Damped-least-squares IK on an ArmModel (uses its own model data via ``update_kinematics``); the
    iteration is ``core_kernels.ik_iterate`` (buffers: parameter vector with q_comfort, the clip limits and
    the bands as views; state [q, err])."""

    def __init__(self, model: ArmModel, params: IKParams, q_comfort: np.ndarray | None = None) -> None:
        n = model.nv
        self.model, self.params = model, params
        m = params.limit_margin
        par = self._par = np.zeros(5 * n + 7)
        self.q_comfort = par[0:n]
        self.lo, self.hi = par[n:2 * n], par[2 * n:3 * n]
        self.lo_band, self.hi_band = par[3 * n:4 * n], par[4 * n:5 * n]
        self.q_comfort[:] = np.asarray(model.q_neutral if q_comfort is None else q_comfort, dtype=float)
        self.lo[:] = model.q_lower + 1e-3  # hard clip, just inside the URDF limits
        self.hi[:] = model.q_upper - 1e-3
        self.lo_band[:] = model.q_lower + m
        self.hi_band[:] = model.q_upper - m
        par[5 * n:] = (params.damping, params.gain, params.max_step, params.damping * params.posture_gain,
                       params.damping * params.limit_gain, params.posture_gain, params.limit_gain)
        self._st = np.zeros(n + 6)
        self.q = self._st[0:n]  # current solution [rad]
        self.q[:] = self.q_comfort
        self.err = self._st[n:n + 6]  # pose error of the last pose_error() / solve() call [m, rad]
        self._wk = np.zeros(ik_workspace_size(n))
        self._X = np.eye(3)
        self._band_ok = bool(np.all(self.lo_band <= self.hi_band))  # the clip form of the barrier holds
        # compile / load now, on scratch copies, with the types of the 1 kHz path
        ik_iterate(model.J, model.p_ee, model.R_ee, np.zeros(3), np.eye(3), self._band_ok, par, self._st.copy(),
                   self._wk.copy())
        pose_error_kernel(model.p_ee, model.R_ee, np.zeros(3), np.eye(3), np.zeros(6), self._X)

    def pose_error(self, p_des: np.ndarray, R_des: np.ndarray) -> np.ndarray:
        """e at the model's current kinematics (update_kinematics must have run)."""
        m = self.model
        pose_error_kernel(m.p_ee, m.R_ee, _arr(p_des, (3,)), _arr(R_des, (3, 3)), self.err, self._X)
        return self.err

    def iterate(self, p_des: np.ndarray, R_des: np.ndarray) -> np.ndarray:
        """One DLS + null-space iteration from self.q; returns the updated self.q.

        dq = J# (k e) + (I - J# J) z with J# = J^T (J J^T + lambda^2 I)^-1 is, by the push-through identity
        J^T (J J^T + lambda^2 I)^-1 = (J^T J + lambda^2 I)^-1 J^T, the solution of
            (J^T J + lambda^2 I) dq = J^T (k e) + lambda^2 z,
        i.e. the least-squares solution of [J; lambda I] dq = [k e; lambda z]: one QR (in the kernel)
        instead of forming J J^T, J z, the 6x6 solve and J^T x. The rotation error is evaluated as
        R log(R^T R_des) = log(R_des R^T)."""
        m = self.model
        m.update_kinematics(self.q)
        self.step_at_kinematics(_arr(p_des, (3,)), _arr(R_des, (3, 3)))
        return self.q

    def step_at_kinematics(self, p_des: np.ndarray, R_des: np.ndarray) -> None:
        """The iteration with the model's kinematics already at self.q (p_des (3,), R_des (3, 3) float arrays;
        checked: the kernel does not bounds-check)."""
        if p_des.shape != (3,) or R_des.shape != (3, 3):
            raise ValueError("DlsIK.step_at_kinematics: p_des (3,) and R_des (3, 3) expected")
        m = self.model
        ik_iterate(m.J, m.p_ee, m.R_ee, p_des, R_des, self._band_ok, self._par, self._st, self._wk)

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


def _arr(x, shape: tuple[int, ...]) -> np.ndarray:
    """x as a float64 C-contiguous array of the given shape (the kernels do not bounds-check)."""
    a = np.ascontiguousarray(x, dtype=float)
    if a.shape != shape:
        raise ValueError(f"expected shape {shape}, got {a.shape}")
    return a
