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

import numpy as np

from teleop.config import doc

from .arm_model import ArmModel
from .core_kernels import observer_update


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
    """eq. 8 at a fixed period; ``update`` expects ``model.update(q, dq)`` to have run for this sample.

    The arithmetic is ``core_kernels.observer_update``; this class owns its buffers (layout there):
    ``a``, ``b``, ``fc`` are views of the parameter vector, ``r`` and ``w_ext`` views of the state."""

    def __init__(self, model: ArmModel, params: ObserverParams, dt: float) -> None:
        n = model.nv
        self.model, self.params, self.dt = model, params, float(dt)
        self._k_e = np.asarray(params.k_e, dtype=float)
        for name in ("k_e", "friction_viscous", "friction_coulomb"):
            if len(getattr(params, name)) != n:
                raise ValueError(f"observer.{name} must have {n} entries")
        self._par = np.zeros(4 * n + 4)
        self.a = self._par[0:n]  # exp(-K_E dt)
        self._1ma = self._par[n:2 * n]
        self.b = self._par[2 * n:3 * n]
        self.fc = self._par[3 * n:4 * n]
        self._set_dt(self.dt)
        self.b[:] = params.friction_viscous
        self.fc[:] = params.friction_coulomb
        self._par[4 * n:] = (params.friction_eps, params.damping**2, params.force_max, params.torque_max)
        self._st = np.zeros(2 * n + 6)
        self.r = self._st[0:n]  # residual r ~ tau_ext (eq. 8) [N m]
        self.w_ext = self._st[n:n + 6]  # w_ext_hat = [f; tau] at the handle, in O [N, N m]
        self._p_prev = self._st[n + 6:]  # generalised momentum at the previous sample
        self._wk = np.zeros(84 + 2 * n)
        self._started = False
        self._warm_up(n)

    def _warm_up(self, n: int) -> None:
        """Compile (or load) the kernel now, on scratch buffers."""
        m, z = self.model, np.zeros(n)
        observer_update(m.M, m.C, m.g, m.J, z, z, self.dt, True, self._par.copy(), np.zeros_like(self._st),
                        np.zeros_like(self._wk))

    def _set_dt(self, dt: float) -> None:
        self.a[:] = np.exp(-self._k_e * dt)
        self._1ma[:] = 1.0 - self.a
        self._dt_a = dt  # the dt that self.a was computed for

    def reset(self) -> None:
        self.r[:] = 0.0
        self.w_ext[:] = 0.0
        self._started = False

    def period(self, dt: float | None) -> float:
        """The sample period to use (None: nominal); refreshes a = exp(-K_E dt) when dt changed by > 1 ns."""
        if dt is None:
            return self.dt
        if dt != self._dt_a and abs(dt - self._dt_a) > 1e-9:
            self._set_dt(dt)
        return dt

    def update(self, dq: np.ndarray, tau: np.ndarray, dt: float | None = None) -> np.ndarray:
        """One sample with the applied (clipped) joint torque tau; returns w_ext_hat (a live buffer).

        ``dt``: measured time since the previous sample (default: the nominal period); with a
        jittery real loop the momentum difference must be divided by the time that really passed.
        """
        m = self.model
        dq, tau = _vec(dq, m.nv), _vec(tau, m.nv)
        dt = self.period(dt)
        self._started = observer_update(m.M, m.C, m.g, m.J, dq, tau, dt, self._started, self._par, self._st,
                                        self._wk)
        return self.w_ext

    def update_lists(self, dq: np.ndarray, dql: list[float], taul: list[float], gl: list[float],
                     dt: float | None = None) -> np.ndarray:
        """``update`` with tau and g(q) given as floats (``dql``, the floats of dq, is not needed)."""
        m = self.model
        dq, tau, g = _vec(dq, m.nv), _vec(taul, m.nv), _vec(gl, m.nv)
        dt = self.period(dt)
        self._started = observer_update(m.M, m.C, g, m.J, dq, tau, dt, self._started, self._par, self._st,
                                        self._wk)
        return self.w_ext


def _vec(x, n: int) -> np.ndarray:
    """x as a float64 C-contiguous (n,) array (the kernels do not bounds-check)."""
    x = np.ascontiguousarray(x, dtype=float)
    if x.shape != (n,):
        raise ValueError(f"expected shape ({n},), got {x.shape}")
    return x
