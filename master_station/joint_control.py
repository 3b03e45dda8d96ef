"""Low-level joint controller: PD on the IK solution + model gravity compensation, torque-limited.

    tau = g(q) + tau_f_ff(dq_des) + K_p (q_des - q) + K_d (dq_des - dq) - k_c r,  |tau_i| <= tau_max_i

Under a steady hand force f the handle therefore sits at p_d plus the PD's static deflection
J K_p^-1 J^T f (a stiff series spring, ~150 N/m at the handle, in series with the admittance's
P_t = 40 N/m). The command (eq. 10) uses p_d, so this only changes the feel, not the twist.

The optional last term (k_c = ``ext_comp``) cancels the observer residual r ~ J^T w_ext, a
disturbance-observer feed-forward that would remove that deflection. It is OFF by default: in the
sim it destabilises the arm as soon as the operator's grasp is stiff (k_hand >= 1000 N/m limit-
cycles at ~15 rad/s), because the 25 ms observer lag sits inside the hand-arm resonance. Higher
K_p shrinks the deflection but also the margin against a very stiff grasp (3 x K_p fails at
10 kN/m); the defaults stay stable from 200 N/m to 10 kN/m (tests/master_station/test_core.py).

K_p, K_d are chosen per joint against the reflected inertia (armature + link): at 1 kHz the
closed joint loop must stay well below the Nyquist rate; defaults give ~15-25 Hz joint bandwidth
on the shoulder and a stiff-enough wrist for the handle to track the admittance reference.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from teleop.config import doc

from .core_kernels import joint_pd


@dataclass(frozen=True)
class JointControlParams:
    kp: tuple[float, ...] = field(
        default=(60.0, 60.0, 40.0, 40.0, 15.0, 15.0, 10.0), metadata=doc("K_p per joint [N m/rad]")
    )
    kd: tuple[float, ...] = field(
        default=(1.2, 1.2, 0.8, 0.8, 0.25, 0.25, 0.15), metadata=doc("K_d per joint [N m s/rad]")
    )
    friction_ff: float = field(
        default=1.0, metadata=doc("fraction of the observer's nominal friction fed forward on dq_des [-]")
    )
    ext_comp: float = field(
        default=0.0,
        metadata=doc("fraction of the observer residual r cancelled in tau (DOB feed-forward, see above)"),
    )
    tau_scale: float = field(default=1.0, metadata=doc("fraction of the URDF effort limits the controller may use [-]"))


class JointPD:
    """Torque law above (``core_kernels.joint_pd``), with preallocated output; the gains, friction and
    limits are views of one parameter vector."""

    def __init__(
        self,
        params: JointControlParams,
        tau_max: np.ndarray,
        friction_viscous: np.ndarray | None = None,
        friction_coulomb: np.ndarray | None = None,
        friction_eps: float = 0.02,
    ) -> None:
        n = len(tau_max)
        self.params = params
        par = self._par = np.zeros(5 * n + 2)
        self.kp, self.kd, self.b, self.fc = par[0:n], par[n:2 * n], par[2 * n:3 * n], par[3 * n:4 * n]
        self.tau_max = par[4 * n:5 * n]
        self.kp[:] = params.kp
        self.kd[:] = params.kd
        self.tau_max[:] = params.tau_scale * np.asarray(tau_max, dtype=float)
        self.b[:] = params.friction_ff * (np.zeros(n) if friction_viscous is None else np.asarray(friction_viscous))
        self.fc[:] = params.friction_ff * (np.zeros(n) if friction_coulomb is None else np.asarray(friction_coulomb))
        self.eps = friction_eps
        par[5 * n:] = (friction_eps, params.ext_comp)
        self.tau = np.zeros(n)  # commanded joint torque tau^[jnt] [N m]
        self.saturated = np.zeros(n, dtype=bool)
        self._n = (n,)
        z = np.zeros(n)
        joint_pd(z, z, z, z, z, z, False, par, np.zeros(n), np.zeros(n, dtype=bool))  # compile / load now

    def compute(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        q_des: np.ndarray,
        dq_des: np.ndarray,
        g: np.ndarray,
        r: np.ndarray | None = None,
    ) -> np.ndarray:
        """The torque law into the live tau buffer (and the saturation flags); returns tau."""
        v = self._vec
        rr = self.tau if r is None else v(r)
        joint_pd(v(q), v(dq), v(q_des), v(dq_des), v(g), rr, r is not None, self._par, self.tau, self.saturated)
        return self.tau

    def compute_lists(
        self,
        q: list[float],
        dq: list[float],
        q_des: list[float],
        dq_des: list[float],
        g: list[float],
        r: list[float] | None = None,
    ) -> np.ndarray:
        """``compute`` with the vectors given as float lists."""
        return self.compute(q, dq, q_des, dq_des, g, r)

    def _vec(self, x) -> np.ndarray:
        a = np.ascontiguousarray(x, dtype=float)
        if a.shape != self._n:
            raise ValueError(f"expected shape {self._n}, got {a.shape}")
        return a

    def gravity_only(self, g: np.ndarray) -> np.ndarray:
        np.clip(g, -self.tau_max, self.tau_max, out=self.tau)
        return self.tau
