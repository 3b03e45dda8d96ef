"""Admittance controller (paper eq. 9): desired handle pose as a mass-spring-damper at neutral.

    M_t ddp_d + C_t dp_d + P_t (p_d - p_0) = f_ext_hat + f_filt                (in O)
    M_r dOm_d + C_r Om_d + P_r e_R = R_d^T (tau_ext_hat + tau_filt)            (in B2_d)
    e_R = 1/2 (R_0^T R_d - R_d^T R_0)^vee,   dR_d = R_d (Om_d)_x

Default tuning (documented in master_core.toml too): the handle should feel *light* (small virtual
mass, so a 1 N nudge accelerates it at ~1 m/s^2) yet come back to neutral by itself in about a
second when released. Translation: M_t = 1 kg, P_t = 40 N/m -> omega_n = 6.3 rad/s; critical
damping C_t = 2 sqrt(M_t P_t) = 12.6 N s/m -> 2 % settling in ~5.8/omega_n = 0.9 s. A 5 N push
holds the handle 12.5 cm off neutral. Rotation: same omega_n and damping ratio with
M_r = 0.025 kg m^2, P_r = 1.0 N m/rad, C_r = 0.316 N m s/rad (0.3 N m -> 17 deg).

Integration: semi-implicit Euler at the device period (stable for omega_n dt << 2), with the
deviation clamped to a workspace bound (max offset, max angle) so a wrench spike cannot command
the arm out of reach; velocity along a clamped direction is removed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from teleop.config import doc


@dataclass(frozen=True)
class AdmittanceParams:
    mass_t: tuple[float, float, float] = field(default=(1.0, 1.0, 1.0), metadata=doc("M_t diagonal [kg]"))
    damping_t: tuple[float, float, float] = field(default=(12.6, 12.6, 12.6), metadata=doc("C_t diagonal [N s/m]"))
    stiffness_t: tuple[float, float, float] = field(default=(40.0, 40.0, 40.0), metadata=doc("P_t diagonal [N/m]"))
    inertia_r: tuple[float, float, float] = field(default=(0.025, 0.025, 0.025), metadata=doc("M_r diagonal [kg m^2]"))
    damping_r: tuple[float, float, float] = field(
        default=(0.316, 0.316, 0.316), metadata=doc("C_r diagonal [N m s/rad]")
    )
    stiffness_r: tuple[float, float, float] = field(default=(1.0, 1.0, 1.0), metadata=doc("P_r diagonal [N m/rad]"))
    max_offset: float = field(default=0.15, metadata=doc("bound on ||p_d - p_0|| [m]"))
    max_angle: float = field(default=0.8, metadata=doc("bound on the angle of R_0^T R_d [rad]"))


class Admittance:
    """State (p_d, dp_d, R_d, Om_d) of eq. 9; ``step`` advances it by dt."""

    def __init__(self, params: AdmittanceParams, p0: np.ndarray, R0: np.ndarray) -> None:
        self.params = params
        self.inv_m_t = 1.0 / np.asarray(params.mass_t, dtype=float)
        self.c_t = np.asarray(params.damping_t, dtype=float)
        self.k_t = np.asarray(params.stiffness_t, dtype=float)
        self.inv_m_r = 1.0 / np.asarray(params.inertia_r, dtype=float)
        self.c_r = np.asarray(params.damping_r, dtype=float)
        self.k_r = np.asarray(params.stiffness_r, dtype=float)
        self.p0 = np.array(p0, dtype=float)  # neutral handle position p_0 in O [m]
        self.R0 = np.array(R0, dtype=float)  # neutral handle orientation R_0 (O <- B2)
        self.p_d = self.p0.copy()  # desired position p_d [m]
        self.v_d = np.zeros(3)  # dp_d [m/s]
        self.R_d = self.R0.copy()  # desired orientation R_d
        self.om_d = np.zeros(3)  # Om_d, in the desired handle frame [rad/s]
        self.e_R = np.zeros(3)  # e_R^[ee] (eq. 9)
        self._X = np.eye(3)  # R0^T R_d
        self._dp = np.zeros(3)
        self._cos_max = float(np.cos(params.max_angle))

    def reset(self, p: np.ndarray | None = None, R: np.ndarray | None = None) -> None:
        """Re-anchor the state at rest at (p, R) (default: neutral)."""
        self.p_d[:] = self.p0 if p is None else p
        self.R_d[:] = self.R0 if R is None else R
        self.v_d[:] = 0.0
        self.om_d[:] = 0.0
        self._update_error()

    def step(self, wrench_O: np.ndarray, dt: float) -> None:
        """Advance eq. 9 by dt under w = w_ext_hat + w_filt = [f; tau], both in O."""
        # translation
        pr, p, v = self.params, self.p_d, self.v_d
        dp = self._dp
        np.subtract(p, self.p0, out=dp)
        acc = wrench_O[:3] - self.c_t * v - self.k_t * dp
        acc *= dt * self.inv_m_t
        v += acc
        p += dt * v
        np.subtract(p, self.p0, out=dp)
        n = float(np.sqrt(dp @ dp))
        if n > pr.max_offset:  # workspace bound
            u = dp / n
            p[:] = self.p0 + pr.max_offset * u
            v -= max(float(v @ u), 0.0) * u
        # rotation, torque mapped into the desired handle frame
        om = self.om_d
        dom = self.R_d.T @ wrench_O[3:] - self.c_r * om - self.k_r * self.e_R
        dom *= dt * self.inv_m_r
        om += dom
        np.dot(self.R_d, pin.exp3(dt * om), out=self._X)
        self.R_d[:] = self._X
        self._update_error()
        if 0.5 * (np.trace(self._X) - 1.0) < self._cos_max:  # angle of R0^T R_d beyond the bound
            rv = pin.log3(self._X)
            u = rv / float(np.sqrt(rv @ rv))
            self.R_d[:] = self.R0 @ pin.exp3(pr.max_angle * u)
            om -= max(float(om @ u), 0.0) * u
            self._update_error()

    def _update_error(self) -> None:
        # e_R = 1/2 (R0^T R_d - R_d^T R0)^vee, as teleop.lie.attitude_error(R_d, R0), inlined
        X = self._X
        np.dot(self.R0.T, self.R_d, out=X)
        self.e_R[0] = 0.5 * (X[2, 1] - X[1, 2])
        self.e_R[1] = 0.5 * (X[0, 2] - X[2, 0])
        self.e_R[2] = 0.5 * (X[1, 0] - X[0, 1])

    def deviation(self, out: np.ndarray) -> np.ndarray:
        """e_ee = [p_d - p_0; e_R] (eq. 10), written into out (6,)."""
        out[:3] = self.p_d - self.p0
        out[3:] = self.e_R
        return out
