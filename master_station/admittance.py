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

import math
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
        self._rv = np.zeros(3)
        # the gains as float tuples for the scalar arithmetic in step()
        self._inv_m_t, self._c_t, self._k_t = (tuple(x.tolist()) for x in (self.inv_m_t, self.c_t, self.k_t))
        self._inv_m_r, self._c_r, self._k_r = (tuple(x.tolist()) for x in (self.inv_m_r, self.c_r, self.k_r))

    def reset(self, p: np.ndarray | None = None, R: np.ndarray | None = None) -> None:
        """Re-anchor the state at rest at (p, R) (default: neutral)."""
        self.p_d[:] = self.p0 if p is None else p
        self.R_d[:] = self.R0 if R is None else R
        self.v_d[:] = 0.0
        self.om_d[:] = 0.0
        self._update_error()

    def step(self, wrench_O: np.ndarray, dt: float) -> None:
        """Advance eq. 9 by dt under w = w_ext_hat + w_filt = [f; tau], both in O.

        3-vector arithmetic is done on Python floats (one ``tolist`` in, one slice write out per
        vector): on arrays this small every numpy call costs more than the arithmetic itself."""
        pr = self.params
        fx, fy, fz, tx, ty, tz = wrench_O.tolist()
        # translation
        p0x, p0y, p0z = self.p0.tolist()
        px, py, pz = self.p_d.tolist()
        vx, vy, vz = self.v_d.tolist()
        cx, cy, cz = self._c_t
        kx, ky, kz = self._k_t
        mx, my, mz = self._inv_m_t
        vx += (fx - cx * vx - kx * (px - p0x)) * (dt * mx)
        vy += (fy - cy * vy - ky * (py - p0y)) * (dt * my)
        vz += (fz - cz * vz - kz * (pz - p0z)) * (dt * mz)
        px += dt * vx
        py += dt * vy
        pz += dt * vz
        dx, dy, dz = px - p0x, py - p0y, pz - p0z
        n = math.sqrt(dx * dx + dy * dy + dz * dz)
        if n > pr.max_offset:  # workspace bound
            ux, uy, uz = dx / n, dy / n, dz / n
            px, py, pz = p0x + pr.max_offset * ux, p0y + pr.max_offset * uy, p0z + pr.max_offset * uz
            vu = max(vx * ux + vy * uy + vz * uz, 0.0)
            vx, vy, vz = vx - vu * ux, vy - vu * uy, vz - vu * uz
        self.p_d[:] = (px, py, pz)
        self.v_d[:] = (vx, vy, vz)
        # rotation, torque mapped into the desired handle frame: dom = R_d^T tau - C_r om - P_r e_R
        R_d = self.R_d
        (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = R_d.tolist()
        ox, oy, oz = self.om_d.tolist()
        ex, ey, ez = self.e_R.tolist()
        cx, cy, cz = self._c_r
        kx, ky, kz = self._k_r
        mx, my, mz = self._inv_m_r
        ox += (a00 * tx + a10 * ty + a20 * tz - cx * ox - kx * ex) * (dt * mx)
        oy += (a01 * tx + a11 * ty + a21 * tz - cy * oy - ky * ey) * (dt * my)
        oz += (a02 * tx + a12 * ty + a22 * tz - cz * oz - kz * ez) * (dt * mz)
        rv = self._rv
        rv[:] = (dt * ox, dt * oy, dt * oz)
        np.dot(R_d, pin.exp3(rv), out=self._X)
        R_d[:] = self._X
        tr = self._update_error()
        if 0.5 * (tr - 1.0) < self._cos_max:  # angle of R0^T R_d beyond the bound
            rv = pin.log3(self._X)
            u = rv / float(np.sqrt(rv @ rv))
            self.R_d[:] = self.R0 @ pin.exp3(pr.max_angle * u)
            ux, uy, uz = u.tolist()
            ou = max(ox * ux + oy * uy + oz * uz, 0.0)
            ox, oy, oz = ox - ou * ux, oy - ou * uy, oz - ou * uz
            self._update_error()
        self.om_d[:] = (ox, oy, oz)

    def _update_error(self) -> float:
        """e_R = 1/2 (R0^T R_d - R_d^T R0)^vee, as teleop.lie.attitude_error(R_d, R0), inlined.
        Leaves R0^T R_d in self._X and returns its trace."""
        X = self._X
        np.dot(self.R0.T, self.R_d, out=X)
        (x00, x01, x02), (x10, x11, x12), (x20, x21, x22) = X.tolist()
        self.e_R[:] = (0.5 * (x21 - x12), 0.5 * (x02 - x20), 0.5 * (x10 - x01))
        return x00 + x11 + x22

    def deviation(self, out: np.ndarray) -> np.ndarray:
        """e_ee = [p_d - p_0; e_R] (eq. 10), written into out (6,)."""
        out[:] = self.deviation_values()
        return out

    def deviation_values(self) -> tuple[float, float, float, float, float, float]:
        """e_ee = [p_d - p_0; e_R] (eq. 10) as floats."""
        px, py, pz = self.p_d.tolist()
        p0x, p0y, p0z = self.p0.tolist()
        ex, ey, ez = self.e_R.tolist()
        return px - p0x, py - p0y, pz - p0z, ex, ey, ez
