"""External wrench observer: generalised-momentum residual (paper eq. 8, De Luca et al. 2006).

Continuous form: r = K_E [p(t) - p(0) - int_0^t (tau + C^T dq - g + tau_f + r) ds], p = M(q) dq,
so that dr/dt = K_E (tau_ext - r): r is a first-order low-pass of the external joint torque.

Discretisation (exact for a piecewise-constant tau_ext over one period dt): with
y_k = (p_k - p_{k-1}) / dt - (tau + C^T dq - g + tau_f)_k  (a one-step estimate of tau_ext),
    r_k = a r_{k-1} + (1 - a) y_k,   a = exp(-K_E dt)   (per joint).
This is unconditionally stable for any K_E dt (the forward-Euler version of eq. 8 diverges for
K_E dt > 2) and telescopes to eq. 8 as dt -> 0. The momentum difference, not the measured
acceleration, is what enters, so no dq differentiation noise is amplified beyond one step.
dt is the measured time between samples when the caller passes it (a jittery real-time loop),
else the nominal period.

Nominal joint friction tau_f = -b dq - f_c tanh(dq / eps) is added to the model torque (paper eq. 8
has none): without it, the sim's (and the real arm's) friction shows up as a phantom operator
wrench whenever the arm moves. At rest tau_f = 0 either way.

Wrench: w_ext_hat = (J_ee^T)^dagger r with a damped pseudo-inverse
(J^T)^# = (J J^T + lambda^2 I)^-1 J, whose gain is bounded by 1/(2 lambda) near singularities;
the result is then clamped to a maximum force/torque norm.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from math import tanh

import numpy as np

from teleop.config import doc

from .arm_model import ArmModel
from .linalg import clamp_wrench, spd_solve


@dataclass(frozen=True)
class ObserverParams:
    k_e: tuple[float, ...] = field(
        default=(40.0,) * 7, metadata=doc("K_E, residual bandwidth per joint (eq. 8) [1/s]; 40 -> 25 ms")
    )
    friction_viscous: tuple[float, ...] = field(
        default=(0.02,) * 7, metadata=doc("nominal viscous friction b per joint [N m s/rad]")
    )
    friction_coulomb: tuple[float, ...] = field(
        default=(0.01,) * 7, metadata=doc("nominal Coulomb friction f_c per joint [N m]")
    )
    friction_eps: float = field(default=0.02, metadata=doc("tanh regularisation speed of Coulomb friction [rad/s]"))
    damping: float = field(default=0.01, metadata=doc("lambda of the damped pseudo-inverse of J_ee^T [-]"))
    force_max: float = field(default=40.0, metadata=doc("clamp on ||f_ext_hat|| [N]"))
    torque_max: float = field(default=5.0, metadata=doc("clamp on ||tau_ext_hat|| [N m]"))


class MomentumObserver:
    """eq. 8 at a fixed period; ``update`` expects ``model.update(q, dq)`` to have run for this sample."""

    def __init__(self, model: ArmModel, params: ObserverParams, dt: float) -> None:
        n = model.nv
        self.model, self.params, self.dt = model, params, float(dt)
        self._k_e = np.asarray(params.k_e, dtype=float)
        self.a = np.exp(-self._k_e * self.dt)  # exp(-K_E dt)
        self._1ma = 1.0 - self.a
        self._dt_a = self.dt  # the dt that self.a was computed for
        self._a_l, self._1ma_l = self.a.tolist(), self._1ma.tolist()
        self.b = np.asarray(params.friction_viscous, dtype=float)
        self.fc = np.asarray(params.friction_coulomb, dtype=float)
        self._b_l, self._fc_l = self.b.tolist(), self.fc.tolist()
        self.r = np.zeros(n)  # residual r ~ tau_ext (eq. 8) [N m]
        self.w_ext = np.zeros(6)  # w_ext_hat = [f; tau] at the handle, in O [N, N m]
        self._p_prev: list[float] = [0.0] * n  # generalised momentum at the previous sample
        self._Jr = np.zeros(6)
        self._A = np.zeros((6, 6))
        self._lam2 = params.damping**2 * np.eye(6)
        self._started = False

    def reset(self) -> None:
        self.r[:] = 0.0
        self.w_ext[:] = 0.0
        self._started = False

    def update(self, dq: np.ndarray, tau: np.ndarray, dt: float | None = None) -> np.ndarray:
        """One sample with the applied (clipped) joint torque tau; returns w_ext_hat (a live buffer).

        ``dt``: measured time since the previous sample (default: the nominal period); with a
        jittery real loop the momentum difference must be divided by the time that really passed.
        """
        return self.update_lists(dq, dq.tolist(), tau.tolist(), self.model.g.tolist(), dt)

    def update_lists(self, dq: np.ndarray, dql: list[float], taul: list[float], gl: list[float],
                     dt: float | None = None) -> np.ndarray:
        """``update`` with dq also given as floats (dql) and tau, g(q) as floats: the per-joint
        arithmetic runs on Python floats (on 7-vectors each numpy call costs more than its arithmetic)."""
        m = self.model
        if dt is None:
            dt = self.dt
        elif dt != self._dt_a and abs(dt - self._dt_a) > 1e-9:
            self.a = np.exp(-self._k_e * dt)
            self._1ma = 1.0 - self.a
            self._a_l, self._1ma_l = self.a.tolist(), self._1ma.tolist()
            self._dt_a = dt
        p = np.dot(m.M, dq).tolist()  # p = M(q) dq
        if not self._started:
            self._p_prev = p
            self._started = True
            return self.w_ext
        ct = np.dot(dq, m.C).tolist()  # C^T dq (eq. 8), without materialising the transpose
        eps = self.params.friction_eps
        # y = (p - p_prev) / dt - tau - C^T dq + g - tau_f,  -tau_f = b dq + f_c tanh(dq / eps)  (nominal friction)
        # r = a r + (1 - a) y
        r = [ri * ai + ((pi - ppi) / dt - ti - ci + gi + bi * di + fi * tanh(di / eps)) * oi
             for ri, ai, oi, pi, ppi, ti, ci, gi, bi, di, fi in zip(
                 self.r.tolist(), self._a_l, self._1ma_l, p, self._p_prev, taul, ct, gl, self._b_l, dql, self._fc_l,
                 strict=True)]
        self.r[:] = r
        self._p_prev = p  # this sample's momentum becomes the previous one
        J = m.J
        A = self._A
        np.dot(J, J.T, out=A)
        A += self._lam2
        np.dot(J, self.r, out=self._Jr)
        fx, fy, fz, tx, ty, tz = spd_solve(A, self._Jr).tolist()  # (J^T)^# r, damped
        pr = self.params
        self.w_ext[:] = clamp_wrench(fx, fy, fz, tx, ty, tz, pr.force_max, pr.torque_max)
        return self.w_ext
