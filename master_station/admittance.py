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

from teleop.config import doc

from .core_kernels import admittance_error, admittance_step, deviation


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
    """State (p_d, dp_d, R_d, Om_d) of eq. 9; ``step`` advances it by dt (``core_kernels.admittance_step``).

    The gains, p_0 and R_0 are views of one parameter vector, the state arrays views of one state vector
    (layout in core_kernels); write them in place, never rebind them."""

    def __init__(self, params: AdmittanceParams, p0: np.ndarray, R0: np.ndarray) -> None:
        self.params = params
        par = self._par = np.zeros((11, 3))  # layout: core_kernels (rows of 3)
        self.inv_m_t, self.c_t, self.k_t = par[0], par[1], par[2]
        self.inv_m_r, self.c_r, self.k_r = par[3], par[4], par[5]
        self.inv_m_t[:] = 1.0 / np.asarray(params.mass_t, dtype=float)
        self.c_t[:] = params.damping_t
        self.k_t[:] = params.stiffness_t
        self.inv_m_r[:] = 1.0 / np.asarray(params.inertia_r, dtype=float)
        self.c_r[:] = params.damping_r
        self.k_r[:] = params.stiffness_r
        self.p0 = par[6]  # neutral handle position p_0 in O [m]
        self.R0 = par[7:10]  # neutral handle orientation R_0 (O <- B2)
        self.p0[:] = np.asarray(p0, dtype=float)
        self.R0[:] = np.asarray(R0, dtype=float)
        self._cos_max = float(np.cos(params.max_angle))
        par[10] = (params.max_offset, self._cos_max, params.max_angle)
        st = self._st = np.zeros((10, 3))
        self.p_d = st[0]  # desired position p_d [m]
        self.v_d = st[1]  # dp_d [m/s]
        self.R_d = st[2:5]  # desired orientation R_d
        self.om_d = st[5]  # Om_d, in the desired handle frame [rad/s]
        self.e_R = st[6]  # e_R^[ee] (eq. 9)
        self._X = st[7:10]  # R0^T R_d
        self._wk = np.zeros((6, 3))
        self.p_d[:] = self.p0
        self.R_d[:] = self.R0
        self._X[:] = np.eye(3)
        self._e = np.zeros(6)
        # compile / load the kernels now (scratch copies of the buffers)
        z = np.zeros(6)
        admittance_step(z, z, True, 1e-3, par, st.copy(), self._wk.copy())
        admittance_error(par, st.copy())
        deviation(par, st, self._e)

    def reset(self, p: np.ndarray | None = None, R: np.ndarray | None = None) -> None:
        """Re-anchor the state at rest at (p, R) (default: neutral)."""
        self.p_d[:] = self.p0 if p is None else p
        self.R_d[:] = self.R0 if R is None else R
        self.v_d[:] = 0.0
        self.om_d[:] = 0.0
        admittance_error(self._par, self._st)

    def step(self, wrench_O: np.ndarray, dt: float) -> None:
        """Advance eq. 9 by dt under w = w_ext_hat + w_filt = [f; tau], both in O."""
        w = np.ascontiguousarray(wrench_O, dtype=float)
        if w.shape != (6,):
            raise ValueError("wrench_O must have shape (6,)")
        admittance_step(w, w, False, float(dt), self._par, self._st, self._wk)

    def _update_error(self) -> float:
        """e_R = 1/2 (R0^T R_d - R_d^T R0)^vee, as teleop.lie.attitude_error(R_d, R0).
        Leaves R0^T R_d in self._X and returns its trace."""
        return admittance_error(self._par, self._st)

    def deviation(self, out: np.ndarray) -> np.ndarray:
        """e_ee = [p_d - p_0; e_R] (eq. 10), written into out (6,)."""
        deviation(self._par, self._st, self._e)
        out[:] = self._e
        return out

    def deviation_values(self) -> tuple[float, float, float, float, float, float]:
        """e_ee = [p_d - p_0; e_R] (eq. 10) as floats."""
        deviation(self._par, self._st, self._e)
        return tuple(self._e.tolist())
