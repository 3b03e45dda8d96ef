"""Robust geometric tracking controller (our gRITE formulation, DESIGN.md section 5) and eq. (2), (4).

Errors: e_p = p - p_d, e_v = v - v_d (W); e_R = 1/2 (R_d^T R - R^T R_d)^vee, e_Om = Om - Psi Om_d (B1),
Psi = R^T R_d. Filtered errors s_p = e_v + c_p e_p, s_R = e_Om + c_R e_R; robust integrals
nu' = k_i tanh(s / eps), clipped per axis to +-nu_max (anti-windup).

    f_B1 = R^T (m (dv_d + g e3) - K_p e_p - K_v e_v - nu_p)
    tau  = Om x J Om - J (Om^ Psi Om_d - Psi dOm_d) - K_R e_R - K_Om e_Om - nu_R

so w = w0 + G dxi_d with G = blockdiag(m R^T, J Psi) (eq. 2). Default gains place the linearised closed
loop (inside the tanh linear zone, per axis) at poles (s + 3)^2 (s + 1) for position and
(s + 8)^2 (s + 2) for attitude on the default vehicle: K_v = 7 m, K_p = 10.5 m, k_ip / eps_p = 4.5 m,
c_p = 2; K_Om = 18 J, K_R = 64 J, k_iR / eps_R = 32 J, c_R = 4.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from aerial_station.vehicle import VehicleParams
from teleop.config import doc
from teleop.lie import GRAVITY

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class ControllerParams:
    """Gains of the robust geometric controller (defaults tuned for the default 3.2 kg hexarotor)."""

    K_p: Vec3 = field(default=(33.6, 33.6, 33.6), metadata=doc("position gain K_p [N/m]"))
    K_v: Vec3 = field(default=(22.4, 22.4, 22.4), metadata=doc("velocity gain K_v [N s/m]"))
    c_p: float = field(default=2.0, metadata=doc("position filtered-error weight c_p [1/s]"))
    k_ip: Vec3 = field(default=(7.2, 7.2, 7.2), metadata=doc("position robust-integral rate k_ip [N/s]"))
    eps_p: float = field(default=0.5, metadata=doc("position tanh width eps [m/s]"))
    nu_p_max: float = field(default=20.0, metadata=doc("anti-windup bound on |nu_p| per axis [N]"))
    K_R: Vec3 = field(default=(3.84, 3.84, 7.04), metadata=doc("attitude gain K_R [N m/rad]"))
    K_Om: Vec3 = field(default=(1.08, 1.08, 1.98), metadata=doc("angular-rate gain K_Om [N m s/rad]"))
    c_R: float = field(default=4.0, metadata=doc("attitude filtered-error weight c_R [1/s]"))
    k_iR: Vec3 = field(default=(0.96, 0.96, 1.76), metadata=doc("attitude robust-integral rate [N m/s]"))
    eps_R: float = field(default=0.5, metadata=doc("attitude tanh width eps [rad/s]"))
    nu_R_max: float = field(default=2.0, metadata=doc("anti-windup bound on |nu_R| per axis [N m]"))

    def __post_init__(self) -> None:
        if self.eps_p <= 0 or self.eps_R <= 0:
            raise ValueError("eps_p and eps_R must be positive")
        if self.nu_p_max < 0 or self.nu_R_max < 0:
            raise ValueError("anti-windup bounds must be >= 0")


class Controller:
    """Robust geometric controller on the *nominal* model. ``compute`` returns (w, w0, G)."""

    def __init__(self, vehicle: VehicleParams, params: ControllerParams | None = None):
        self.vehicle = vehicle
        self.params = params = params or ControllerParams()
        self.m = vehicle.mass
        self.J = np.diag(vehicle.inertia)
        self.Jd = np.array(vehicle.inertia, dtype=float)
        self.K_p, self.K_v = np.array(params.K_p), np.array(params.K_v)
        self.K_R, self.K_Om = np.array(params.K_R), np.array(params.K_Om)
        self.k_ip, self.k_iR = np.array(params.k_ip), np.array(params.k_iR)
        self.nu_p = np.zeros(3)  # robust integral, position [N] (W)
        self.nu_R = np.zeros(3)  # robust integral, attitude [N m] (B1)
        self.s_p = np.zeros(3)
        self.s_R = np.zeros(3)
        self.e_p = np.zeros(3)
        self.e_R = np.zeros(3)
        self.w = np.zeros(6)
        self.w0 = np.zeros(6)
        self.G = np.zeros((6, 6))
        self._mg = np.array([0.0, 0.0, self.m * GRAVITY])

    def reset(self) -> None:
        self.nu_p[:] = 0.0
        self.nu_R[:] = 0.0

    def compute(self, p, v, R, Om, p_d, v_d, R_d, Om_d, dv_d, dOm_d):
        """Wrench w = [f_B1; tau_B1], its dxi_d-free part w0 and G (eq. 2). Returned arrays are buffers."""
        e_p = p - p_d
        e_v = v - v_d
        Psi = R.T @ R_d
        M = Psi - Psi.T  # e_R = 1/2 (Psi^T - Psi)^vee
        e_R = np.array([0.5 * M[1, 2], 0.5 * M[2, 0], 0.5 * M[0, 1]])
        PsiOm_d = Psi @ Om_d
        e_Om = Om - PsiOm_d
        self.s_p = e_v + self.params.c_p * e_p
        self.s_R = e_Om + self.params.c_R * e_R
        self.e_p, self.e_R = e_p, e_R
        RT = R.T
        # w0: force part (eq. 2 without m dv_d), torque part (without J Psi dOm_d)
        self.w0[:3] = RT @ (self._mg - self.K_p * e_p - self.K_v * e_v - self.nu_p)
        JOm = self.Jd * Om
        x = Om[1] * PsiOm_d[2] - Om[2] * PsiOm_d[1], Om[2] * PsiOm_d[0] - Om[0] * PsiOm_d[2], \
            Om[0] * PsiOm_d[1] - Om[1] * PsiOm_d[0]  # Om^ Psi Om_d
        self.w0[3] = Om[1] * JOm[2] - Om[2] * JOm[1] - self.Jd[0] * x[0]
        self.w0[4] = Om[2] * JOm[0] - Om[0] * JOm[2] - self.Jd[1] * x[1]
        self.w0[5] = Om[0] * JOm[1] - Om[1] * JOm[0] - self.Jd[2] * x[2]
        self.w0[3:] -= self.K_R * e_R + self.K_Om * e_Om + self.nu_R
        self.G[:3, :3] = self.m * RT
        self.G[3:, 3:] = self.Jd[:, None] * Psi
        self.w[:3] = self.w0[:3] + self.G[:3, :3] @ dv_d
        self.w[3:] = self.w0[3:] + self.G[3:, 3:] @ dOm_d
        return self.w, self.w0, self.G

    def integrate(self, dt: float) -> None:
        """Advance the robust integrals with the last filtered errors (explicit Euler, anti-windup clip)."""
        p = self.params
        self.nu_p += dt * self.k_ip * np.tanh(self.s_p / p.eps_p)
        self.nu_R += dt * self.k_iR * np.tanh(self.s_R / p.eps_R)
        np.clip(self.nu_p, -p.nu_p_max, p.nu_p_max, out=self.nu_p)
        np.clip(self.nu_R, -p.nu_R_max, p.nu_R_max, out=self.nu_R)


def rotor_maps(B_pinv_rotors: np.ndarray, G: np.ndarray, w0: np.ndarray, A_out=None, b_out=None):
    """A_i = E_i B^+ G (n_r, 2, 6) and b_i = E_i B^+ w0 (n_r, 2) (eq. 4)."""
    A = np.matmul(B_pinv_rotors, G, out=A_out)
    b = np.matmul(B_pinv_rotors, w0, out=b_out)
    return A, b
