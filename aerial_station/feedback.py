"""Haptic feedback wrench from the filter corrections (eq. 29-31), in B1 and in W.

w_filt1 = G a_1, a_1 = (xi_1* - xi_c) / T_h            (eq. 29, interaction)
w_filt2 = G a_2, a_2 = T_h (jerk_2* - jerk_nom)          (eq. 30, saturation)
w_filt  = K1 w_filt1 + K2 w_filt2                        (eq. 31)

G = blockdiag(m R^T, J Psi) maps an acceleration cue to a body wrench; the world-frame copy rotates
both the force and the torque part by R. Signs: pushed towards +x (e_p,x > e^M) the interaction filter
raises v_1 above xi_c, so the feedback points +x; blocked while commanding +x (e_p,x < -e^M) it lowers
v_1, so the feedback points -x.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from aerial_station import core_kernels as ck
from teleop.config import doc

Vec6 = tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class FeedbackParams:
    K1: Vec6 = field(default=(0.02, 0.02, 0.02, 0.01, 0.01, 0.01), metadata=doc("diag K1 (eq. 31)"))
    K2: Vec6 = field(default=(0.1, 0.1, 0.1, 0.05, 0.05, 0.05), metadata=doc("diag K2 = 5 K1 (eq. 31)"))
    T_h: float = field(default=0.005, metadata=doc("feedback time constant T_h [s]"))

    def __post_init__(self) -> None:
        if self.T_h <= 0 or min(self.K1) < 0 or min(self.K2) < 0:
            raise ValueError("T_h must be positive and K1, K2 non-negative")


@dataclass
class FeedbackWrench:
    """Feedback parts, each a [force; torque] 6-vector. ``*_body`` in B1, ``*_world`` in W."""

    interaction_body: np.ndarray = field(default_factory=lambda: np.zeros(6))  # K1 w_filt1
    saturation_body: np.ndarray = field(default_factory=lambda: np.zeros(6))  # K2 w_filt2
    total_body: np.ndarray = field(default_factory=lambda: np.zeros(6))  # w_filt
    interaction_world: np.ndarray = field(default_factory=lambda: np.zeros(6))
    saturation_world: np.ndarray = field(default_factory=lambda: np.zeros(6))
    total_world: np.ndarray = field(default_factory=lambda: np.zeros(6))

    def zero(self) -> None:
        for a in (self.interaction_body, self.saturation_body, self.total_body,
                  self.interaction_world, self.saturation_world, self.total_world):
            a[:] = 0.0


def body_to_world(w_body: np.ndarray, R: np.ndarray, out: np.ndarray) -> np.ndarray:
    """[R f; R tau] for a body wrench [f; tau]."""
    out[:3] = R @ w_body[:3]
    out[3:] = R @ w_body[3:]
    return out


class FeedbackFilter:
    """Computes eq. (29-31) into a preallocated :class:`FeedbackWrench` (one kernel call,
    :func:`aerial_station.core_kernels.feedback_wrench`, the function the core's fused kernel runs)."""

    def __init__(self, params: FeedbackParams | None = None, *, buffer=None):
        """``buffer``: optional (6, 6) float64 array for the six parts (default a new one)."""
        self.params = p = params or FeedbackParams()
        self.K1 = np.array(p.K1, dtype=float)
        self.K2 = np.array(p.K2, dtype=float)
        # the six parts are the rows of one buffer [K1 w_filt1, K2 w_filt2, sum (B1) | the same in W]
        self._buf = ck.buffer(buffer, (6, 6))
        self.out = FeedbackWrench(*self._buf)
        # kernel parameters (layout: aerial_station.core_kernels)
        self._prm = np.array([1.0 / p.T_h, p.T_h, *self.K1, *self.K2], dtype=float)
        assert self._prm.shape == (ck.N_FB_PRM,)
        z6 = np.zeros(6)  # warm-up: compile or load the kernel now, not in the loop
        ck.feedback_wrench(np.eye(6), np.eye(3), z6, z6, z6, z6, self._prm, self._buf.copy())

    def compute(self, G, R, xi_1, xi_c, jerk_2, jerk_nom) -> FeedbackWrench:
        """Eq. (29-31), both parts at once."""
        if not ck.feedback_wrench(G, R, xi_1, xi_c, jerk_2, jerk_nom, self._prm, self._buf):
            raise ValueError("FeedbackFilter.compute: expected G (6, 6), R (3, 3) and 6-vectors")
        return self.out
