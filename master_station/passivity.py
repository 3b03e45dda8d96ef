"""Time-domain passivity observer (PO) and controller (PC) on the master's feedback port
(Hannaford & Ryu 2002; Ryu, Kwon & Hannaford 2004 for the bilateral, delayed case).

The port. The haptic channel acts on the master at the admittance (eq. 9): the feedback wrench
w = [f; tau] is added to the operator's estimated wrench and moves the desired handle pose. Its
conjugate port velocity is the admittance's desired twist v = [dp_d; R_d Om_d] (both in the operator
frame O; any frame works as long as w and v are in the same one). Behind the port sits the "network":
the network delay both ways, the aerial station (filters, eq. 29-31), the vehicle and its environment.

Sign convention: power flowing *into the network* is positive,

    P(k) = - w(k) . v(k)          (the network pushes the handle against its motion: P > 0, absorbed)
    E(n) = sum_{k <= n} P(k) dt   (observed energy, the PO)

The network is passive iff E(n) >= 0 for all n; E < 0 means it has generated energy (a delayed wall
pushing the handle back harder than it was pushed, the onset of a delay-induced oscillation). Two
one-ports are observed separately: translation (f, dp_d) and rotation (tau, R_d Om_d).

The PC is a series variable damper at the port, w_out = w - alpha v, alpha >= 0. With the power of
this step predicted from the incoming wrench, E_pred = E(n-1) - g w(n) . v(n) dt (g: the channel's
gain on the way to the admittance), it dissipates exactly the deficit:

    alpha(n) = -E_pred / (|v(n)|^2 dt)   if E_pred < 0, else 0     (capped at alpha_max)

so that E(n) = E_pred + alpha |v|^2 dt = 0 while the cap does not bind. ``observe`` then books the
power of the wrench that was really applied (after the master's own ramp and clamp), so E is exact;
any deficit left by the cap or the clamp is dissipated in the next steps. E is reset when the port is
open (not engaged: no feedback reaches the admittance), so passivity is enforced per engagement and a
long session cannot bank absorbed energy to spend later.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from teleop.config import doc

from .core_kernels import passivity_damp, passivity_observe, port_damp


@dataclass(frozen=True)
class PassivityParams:
    enabled: bool = field(default=False, metadata=doc("run the passivity controller (the variable damper)"))
    observe: bool = field(default=True, metadata=doc("run the passivity observer (energy in the signals)"))
    alpha_max_t: float = field(default=500.0, metadata=doc(
        "cap of the translational damper [N s/m]: 0.5 M_t / dt; above M_t / dt (1000 for the 1 kg, 1 kHz "
        "admittance) one step would reverse the velocity"))
    alpha_max_r: float = field(default=12.5, metadata=doc("cap of the rotational damper [N m s/rad]: 0.5 M_r / dt"))
    v_min: float = field(default=1e-4, metadata=doc("no damping below this port speed [m/s or rad/s]"))
    reset_when_open: bool = field(default=True, metadata=doc("E := 0 while the port is open (not engaged)"))

    def __post_init__(self) -> None:
        if self.alpha_max_t < 0 or self.alpha_max_r < 0 or self.v_min <= 0:
            raise ValueError("alpha_max_* must be >= 0 and v_min > 0")


class PassivityController:
    """PO + PC for the translational and rotational feedback ports; preallocated, no I/O
    (``core_kernels.passivity_damp`` / ``passivity_observe``)."""

    def __init__(self, params: PassivityParams, dt: float) -> None:
        self.params = params
        self.dt = float(dt)
        self._par = np.array([self.dt, params.v_min ** 2, params.alpha_max_t, params.alpha_max_r,
                              float(params.enabled)])
        self._st = np.zeros(6)
        self.energy = self._st[0:2]  # E [J]: translation, rotation (>= 0: passive)
        self.alpha = self._st[2:4]  # damper gains of the last step [N s/m, N m s/rad]
        self.dissipated = self._st[4:6]  # energy the damper took out so far [J]
        self._alpha_max = self._par[2:4]
        self._out = np.zeros(6)
        self._alpha_zero = True  # alpha == 0 (nothing dissipated)
        z, st = np.zeros(6), self._st.copy()  # compile / load now
        passivity_damp(z, z, 1.0, self._par, st, np.zeros(6))
        passivity_observe(z, z, True, self._par, st)
        port_damp(z[:3], np.eye(3), z[:3], np.eye(3), True, np.zeros(12), z, 1.0, self._par, st, np.zeros(6))

    def reset(self) -> None:
        self.energy[:] = 0.0
        self.alpha[:] = 0.0
        self._alpha_zero = True

    def damp(self, w: np.ndarray, v: np.ndarray, gain: float = 1.0) -> np.ndarray:
        """Wrench to hand on to the intake: w - (alpha / gain) v, so the admittance sees g w - alpha v.
        ``w``, ``v``: port wrench and twist (6,), same frame. Returns a live buffer."""
        w, v = _vec6(w), _vec6(v)
        self._alpha_zero = not passivity_damp(w, v, float(gain), self._par, self._st, self._out)
        return self._out

    def damp_at_port(self, w: np.ndarray, v_d: np.ndarray, R_d: np.ndarray, om_d: np.ndarray, R_WO: np.ndarray,
                     rotate: bool, v_ports: np.ndarray, gain: float) -> np.ndarray:
        """``damp`` with the port twist computed first (one kernel call): v = [dp_d; R_d Om_d] in O into
        v_ports[:6], R_WO v (W; v itself when not ``rotate``) into v_ports[6:], and w (in W) damped with the
        W twist. All arguments float64 C arrays of the right shapes (the station's own buffers; checked, as the
        kernel does not bounds-check)."""
        if (w.shape, v_d.shape, R_d.shape, om_d.shape, R_WO.shape, v_ports.shape) != _PORT_SHAPES:
            raise ValueError(f"damp_at_port: expected shapes {_PORT_SHAPES} for w, v_d, R_d, om_d, R_WO, v_ports")
        self._alpha_zero = not port_damp(v_d, R_d, om_d, R_WO, rotate, v_ports, w, gain, self._par, self._st,
                                         self._out)
        return self._out

    def observe(self, w_applied: np.ndarray | None, v: np.ndarray) -> None:
        """Book the power of the wrench the admittance really received this step (None: port open)."""
        if w_applied is None:
            if self.params.reset_when_open:
                self.reset()
            return
        passivity_observe(_vec6(w_applied), _vec6(v), not self._alpha_zero, self._par, self._st)


_PORT_SHAPES = ((6,), (3,), (3, 3), (3,), (3, 3), (12,))


def _vec6(x) -> np.ndarray:
    a = np.ascontiguousarray(x, dtype=float)
    if a.shape != (6,):
        raise ValueError(f"expected shape (6,), got {a.shape}")
    return a
