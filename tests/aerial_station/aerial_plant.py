"""Test helpers: an ideal rigid-body plant (RK4) and a generic KKT checker for convex QPs."""

from __future__ import annotations

import numpy as np
from scipy.optimize import nnls

from teleop.lie import GRAVITY, exp_so3


class RigidBody:
    """m dv = R f_B1 - m g e3 + f_ext (W);  J dOm = tau - Om x J Om + tau_ext (B1); RK4 + exp map."""

    def __init__(self, mass: float, inertia, p=None, R=None):
        self.m = mass
        self.J = np.diag(inertia)
        self.Jinv = np.linalg.inv(self.J)
        self.p = np.zeros(3) if p is None else np.array(p, float)
        self.v = np.zeros(3)
        self.R = np.eye(3) if R is None else np.array(R, float)
        self.Om = np.zeros(3)
        self.f_ext = np.zeros(3)
        self.tau_ext = np.zeros(3)

    def step(self, w_body: np.ndarray, dt: float) -> None:
        f, tau = w_body[:3], w_body[3:]

        def acc(v, Om, R):
            dv = (R @ f + self.f_ext) / self.m - np.array([0, 0, GRAVITY])
            dOm = self.Jinv @ (tau + self.tau_ext - np.cross(Om, self.J @ Om))
            return dv, dOm

        # RK4 on (p, v, Om); attitude propagated with the exp map of the RK4-averaged rate
        R = self.R
        k1v, k1w = acc(self.v, self.Om, R)
        k2v, k2w = acc(self.v + 0.5 * dt * k1v, self.Om + 0.5 * dt * k1w, R)
        k3v, k3w = acc(self.v + 0.5 * dt * k2v, self.Om + 0.5 * dt * k2w, R)
        k4v, k4w = acc(self.v + dt * k3v, self.Om + dt * k3w, R)
        Om_new = self.Om + dt / 6 * (k1w + 2 * k2w + 2 * k3w + k4w)
        self.p = self.p + dt * (self.v + dt / 6 * (k1v + k2v + k3v))
        self.R = R @ exp_so3(0.5 * dt * (self.Om + Om_new))
        self.v = self.v + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        self.Om = Om_new


def kkt_residual(P, q, G, h, z, tol=1e-7):
    """For min 1/2 z^T P z + q^T z s.t. G z <= h: (max violation, stationarity residual) with lambda >= 0
    found by NNLS on the active rows (complementarity holds by construction)."""
    viol = float(np.max(G @ z - h, initial=0.0))
    grad = P @ z + q
    act = np.flatnonzero(G @ z - h > -tol * (1.0 + np.abs(h)))
    if act.size == 0:
        return viol, float(np.linalg.norm(grad))
    lam, res = nnls(G[act].T, -grad)
    return viol, float(res)
