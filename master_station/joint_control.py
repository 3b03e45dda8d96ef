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
from math import tanh

import numpy as np

from teleop.config import doc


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


def _floats(x) -> list[float]:
    return np.asarray(x, dtype=float).tolist()


class JointPD:
    """Torque law above, with preallocated output."""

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
        self.kp = np.asarray(params.kp, dtype=float)
        self.kd = np.asarray(params.kd, dtype=float)
        self.tau_max = params.tau_scale * np.asarray(tau_max, dtype=float)
        self.b = params.friction_ff * (np.zeros(n) if friction_viscous is None else np.asarray(friction_viscous))
        self.fc = params.friction_ff * (np.zeros(n) if friction_coulomb is None else np.asarray(friction_coulomb))
        self.eps = friction_eps
        self.tau = np.zeros(n)  # commanded joint torque tau^[jnt] [N m]
        self.saturated = np.zeros(n, dtype=bool)
        self._neg_tau_max = -self.tau_max
        self._t = np.zeros(n)
        self._kp, self._kd, self._b, self._fc = (x.tolist() for x in (self.kp, self.kd, self.b, self.fc))

    def compute(
        self,
        q: np.ndarray,
        dq: np.ndarray,
        q_des: np.ndarray,
        dq_des: np.ndarray,
        g: np.ndarray,
        r: np.ndarray | None = None,
    ) -> np.ndarray:
        fl = _floats
        return self.compute_lists(fl(q), fl(dq), fl(q_des), fl(dq_des), fl(g), None if r is None else fl(r))

    def compute_lists(
        self,
        q: list[float],
        dq: list[float],
        q_des: list[float],
        dq_des: list[float],
        g: list[float],
        r: list[float] | None = None,
    ) -> np.ndarray:
        """``compute`` with the per-joint torque law fused on Python floats (same operations, same order),
        then saturation flags and clip on the array; returns the live tau buffer."""
        eps = self.eps
        tau = [(qd - qi) * kp + (dqd - dqi) * kd + gi + bi * dqd + fi * tanh(dqd / eps)
               for qi, dqi, qd, dqd, gi, kp, kd, bi, fi in zip(
                   q, dq, q_des, dq_des, g, self._kp, self._kd, self._b, self._fc, strict=True)]
        k = self.params.ext_comp
        if r is not None and k != 0.0:
            tau = [t - k * ri for t, ri in zip(tau, r, strict=True)]
        out, t = self.tau, self._t
        out[:] = tau
        np.abs(out, out=t)
        np.greater(t, self.tau_max, out=self.saturated)  # before clipping
        np.minimum(out, self.tau_max, out=out)
        np.maximum(out, self._neg_tau_max, out=out)
        return out

    def gravity_only(self, g: np.ndarray) -> np.ndarray:
        np.clip(g, -self.tau_max, self.tau_max, out=self.tau)
        return self.tau
