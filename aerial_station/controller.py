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

import math
from dataclasses import dataclass, field

import numpy as np

from aerial_station.vehicle import VehicleParams
from teleop.config import doc
from teleop.lie import GRAVITY, psi_entries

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
        self.nu = np.zeros(6)  # robust integrals [nu_p (W) [N]; nu_R (B1) [N m]]
        self.nu_p = self.nu[:3]  # views
        self.nu_R = self.nu[3:]
        self._s = (0.0,) * 6  # filtered errors [s_p; s_R]
        self.J_tuple = tuple(float(x) for x in vehicle.inertia)
        self.gains_tuple = tuple(float(x) for x in (*params.K_p, *params.K_v, *params.K_R, *params.K_Om))
        self.ki_tuple = tuple(float(x) for x in (*params.k_ip, *params.k_iR))
        self.e_p = np.zeros(3)
        self.e_R = np.zeros(3)
        # [G | w0 | w] in one (6, 8) buffer: the core maps all three through B^+ with a single matmul
        self.Gw = np.zeros((6, 8))
        self.G = self.Gw[:, :6]
        self.w0 = self.Gw[:, 6]
        self.w = self.Gw[:, 7]
        self._mg = np.array([0.0, 0.0, self.m * GRAVITY])

    def reset(self) -> None:
        self.nu[:] = 0.0
        self._s = (0.0,) * 6

    def compute(self, p, v, R, Om, p_d, v_d, R_d, Om_d, dv_d, dOm_d):
        """Wrench w = [f_B1; tau_B1], its dxi_d-free part w0 and G (eq. 2). Returned arrays are buffers.

        Written with scalar arithmetic on Python floats: for 3-vectors this is several times faster
        than a chain of small NumPy calls, and the control period is dominated by such calls."""
        pr = self.params
        m = self.m
        J1, J2, J3 = self.J_tuple
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R.ravel().tolist()
        P00, P01, P02, P10, P11, P12, P20, P21, P22 = psi_entries(R, R_d)  # Psi = R^T R_d
        eR1, eR2, eR3 = 0.5 * (P12 - P21), 0.5 * (P20 - P02), 0.5 * (P01 - P10)  # 1/2 (Psi^T - Psi)^vee
        w1, w2, w3 = Om.tolist()
        o1, o2, o3 = Om_d.tolist()
        q1 = P00 * o1 + P01 * o2 + P02 * o3  # Psi Om_d
        q2 = P10 * o1 + P11 * o2 + P12 * o3
        q3 = P20 * o1 + P21 * o2 + P22 * o3
        eO1, eO2, eO3 = w1 - q1, w2 - q2, w3 - q3
        px, py, pz = p.tolist()
        dx, dy, dz = p_d.tolist()
        vx, vy, vz = v.tolist()
        ux, uy, uz = v_d.tolist()
        ep1, ep2, ep3 = px - dx, py - dy, pz - dz
        ev1, ev2, ev3 = vx - ux, vy - uy, vz - uz
        c_p, c_R = pr.c_p, pr.c_R
        self._s = (ev1 + c_p * ep1, ev2 + c_p * ep2, ev3 + c_p * ep3,
                   eO1 + c_R * eR1, eO2 + c_R * eR2, eO3 + c_R * eR3)
        self.e_p[:] = (ep1, ep2, ep3)
        self.e_R[:] = (eR1, eR2, eR3)
        Kp1, Kp2, Kp3, Kv1, Kv2, Kv3, KR1, KR2, KR3, KO1, KO2, KO3 = self.gains_tuple
        n1, n2, n3, m1, m2, m3 = self.nu.tolist()
        # force in W without the feedforward: m g e3 - K_p e_p - K_v e_v - nu_p
        gx = -Kp1 * ep1 - Kv1 * ev1 - n1
        gy = -Kp2 * ep2 - Kv2 * ev2 - n2
        gz = m * GRAVITY - Kp3 * ep3 - Kv3 * ev3 - n3
        # torque: Om x J Om - J (Om x Psi Om_d) - K_R e_R - K_Om e_Om - nu_R
        j1, j2, j3 = J1 * w1, J2 * w2, J3 * w3
        t1 = (w2 * j3 - w3 * j2) - J1 * (w2 * q3 - w3 * q2) - KR1 * eR1 - KO1 * eO1 - m1
        t2 = (w3 * j1 - w1 * j3) - J2 * (w3 * q1 - w1 * q3) - KR2 * eR2 - KO2 * eO2 - m2
        t3 = (w1 * j2 - w2 * j1) - J3 * (w1 * q2 - w2 * q1) - KR3 * eR3 - KO3 * eO3 - m3
        w01, w02, w03 = r00 * gx + r10 * gy + r20 * gz, r01 * gx + r11 * gy + r21 * gz, r02 * gx + r12 * gy + r22 * gz
        a1, a2, a3 = dv_d.tolist()
        b1, b2, b3 = dOm_d.tolist()
        # w = w0 + G dxi_d, G = blockdiag(m R^T, J Psi) (eq. 2); one write fills G, w0 and w
        self.Gw[:] = (
            (m * r00, m * r10, m * r20, 0.0, 0.0, 0.0, w01, w01 + m * (r00 * a1 + r10 * a2 + r20 * a3)),
            (m * r01, m * r11, m * r21, 0.0, 0.0, 0.0, w02, w02 + m * (r01 * a1 + r11 * a2 + r21 * a3)),
            (m * r02, m * r12, m * r22, 0.0, 0.0, 0.0, w03, w03 + m * (r02 * a1 + r12 * a2 + r22 * a3)),
            (0.0, 0.0, 0.0, J1 * P00, J1 * P01, J1 * P02, t1, t1 + J1 * (P00 * b1 + P01 * b2 + P02 * b3)),
            (0.0, 0.0, 0.0, J2 * P10, J2 * P11, J2 * P12, t2, t2 + J2 * (P10 * b1 + P11 * b2 + P12 * b3)),
            (0.0, 0.0, 0.0, J3 * P20, J3 * P21, J3 * P22, t3, t3 + J3 * (P20 * b1 + P21 * b2 + P22 * b3)),
        )
        G = self.G
        return self.w, self.w0, G

    @property
    def s_p(self) -> np.ndarray:
        return np.array(self._s[:3])

    @property
    def s_R(self) -> np.ndarray:
        return np.array(self._s[3:])

    def integrate(self, dt: float) -> None:
        """Advance the robust integrals with the last filtered errors (explicit Euler, anti-windup clip)."""
        p = self.params
        ki = self.ki_tuple
        nu = self.nu.tolist()
        out = []
        for k in range(6):
            eps, lim = (p.eps_p, p.nu_p_max) if k < 3 else (p.eps_R, p.nu_R_max)
            x = nu[k] + dt * ki[k] * math.tanh(self._s[k] / eps)
            out.append(lim if x > lim else (-lim if x < -lim else x))
        self.nu[:] = out


def rotor_maps(B_pinv_rotors: np.ndarray, G: np.ndarray, w0: np.ndarray, A_out=None, b_out=None):
    """A_i = E_i B^+ G (n_r, 2, 6) and b_i = E_i B^+ w0 (n_r, 2) (eq. 4)."""
    A = np.matmul(B_pinv_rotors, G, out=A_out)
    b = np.matmul(B_pinv_rotors, w0, out=b_out)
    return A, b
