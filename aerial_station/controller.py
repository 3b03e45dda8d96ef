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

The arithmetic is the numba kernels ``controller_wrench`` / ``controller_integrate`` of
:mod:`aerial_station.core_kernels` (scalar code; the core's fused kernel calls the same functions).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from aerial_station import core_kernels as ck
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

    def __init__(self, vehicle: VehicleParams, params: ControllerParams | None = None, *, buffer=None):
        """``buffer``: optional (N_CTRL_X,) float64 array to keep the state in (the core passes a view of
        its workspace); default a new one."""
        self.vehicle = vehicle
        self.params = params = params or ControllerParams()
        self.m = vehicle.mass
        self.J = np.diag(vehicle.inertia)
        self.Jd = np.array(vehicle.inertia, dtype=float)
        self.K_p, self.K_v = np.array(params.K_p), np.array(params.K_v)
        self.K_R, self.K_Om = np.array(params.K_R), np.array(params.K_Om)
        self.k_ip, self.k_iR = np.array(params.k_ip), np.array(params.k_iR)
        # kernel parameters (layout: aerial_station.core_kernels)
        self.prm = np.array([self.m, GRAVITY, *self.Jd, *self.K_p, *self.K_v, *self.K_R, *self.K_Om, params.c_p,
                             params.c_R, *self.k_ip, *self.k_iR, params.eps_p, params.eps_R, params.nu_p_max,
                             params.nu_R_max], dtype=float)
        assert self.prm.shape == (ck.N_CTRL_PRM,)
        # state: nu (6), s (6), e_p (3), e_R (3), [G | w0 | w] (6 x 8); the attributes are views
        self._x = ck.buffer(buffer, (ck.N_CTRL_X,))
        self.nu = self._x[0:6]  # robust integrals [nu_p (W) [N]; nu_R (B1) [N m]]
        self.nu_p = self.nu[:3]
        self.nu_R = self.nu[3:]
        self._s = self._x[6:12]  # filtered errors [s_p; s_R]
        self.e_p = self._x[12:15]
        self.e_R = self._x[15:18]
        # [G | w0 | w] in one (6, 8) buffer: the core maps all three through B^+ at once
        self.Gw = self._x[18:].reshape(6, 8)
        self.G = self.Gw[:, :6]
        self.w0 = self.Gw[:, 6]
        self.w = self.Gw[:, 7]
        z3, x = np.zeros(3), self._x.copy()  # warm-up (compile or load the kernels now, not in the loop)
        ck.controller_wrench(z3, z3, np.eye(3), z3, z3, z3, np.eye(3), z3, z3, z3, self.prm, x)
        ck.controller_integrate(0.0, self.prm, x)

    def reset(self) -> None:
        self.nu[:] = 0.0
        self._s[:] = 0.0

    def compute(self, p, v, R, Om, p_d, v_d, R_d, Om_d, dv_d, dOm_d):
        """Wrench w = [f_B1; tau_B1], its dxi_d-free part w0 and G (eq. 2). Returned arrays are buffers.

        One kernel call (:func:`aerial_station.core_kernels.controller_wrench`, the same code the core's
        fused kernel runs)."""
        if not ck.controller_wrench(p, v, R, Om, p_d, v_d, R_d, Om_d, dv_d, dOm_d, self.prm, self._x):
            raise ValueError("Controller.compute: expected 3-vectors and 3 x 3 rotation matrices")
        return self.w, self.w0, self.G

    @property
    def s_p(self) -> np.ndarray:
        return self._s[:3].copy()

    @property
    def s_R(self) -> np.ndarray:
        return self._s[3:].copy()

    def integrate(self, dt: float) -> None:
        """Advance the robust integrals with the last filtered errors (explicit Euler, anti-windup clip)."""
        ck.controller_integrate(float(dt), self.prm, self._x)


def rotor_maps(B_pinv_rotors: np.ndarray, G: np.ndarray, w0: np.ndarray, A_out=None, b_out=None):
    """A_i = E_i B^+ G (n_r, 2, 6) and b_i = E_i B^+ w0 (n_r, 2) (eq. 4), in NumPy: the reference the tests
    hold the core's kernel (``core_kernels.pre_step``) against; the core does not call it."""
    A = np.matmul(B_pinv_rotors, G, out=A_out)
    b = np.matmul(B_pinv_rotors, w0, out=b_out)
    return A, b
