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
    """Computes eq. (29-31) into a preallocated :class:`FeedbackWrench`."""

    def __init__(self, params: FeedbackParams | None = None):
        self.params = p = params or FeedbackParams()
        self.K1 = np.array(p.K1, dtype=float)
        self.K2 = np.array(p.K2, dtype=float)
        self.out = FeedbackWrench()
        self._cue = np.zeros((6, 2))
        self._body = np.zeros((6, 2))
        self._K12 = np.stack([self.K1, self.K2], axis=1)


    def compute(self, G, R, xi_1, xi_c, jerk_2, jerk_nom) -> FeedbackWrench:
        o, T_h = self.out, self.params.T_h
        cue = self._cue  # columns a_1 (eq. 29), a_2 (eq. 30)
        np.subtract(xi_1, xi_c, out=cue[:, 0])
        cue[:, 0] /= T_h
        np.subtract(jerk_2, jerk_nom, out=cue[:, 1])
        cue[:, 1] *= T_h
        body = self._body
        np.matmul(G, cue, out=body)
        body *= self._K12  # columns K1 w_filt1, K2 w_filt2
        (i0, s0), (i1, s1), (i2, s2), (i3, s3), (i4, s4), (i5, s5) = body.tolist()
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R.ravel().tolist()
        iw = (r00 * i0 + r01 * i1 + r02 * i2, r10 * i0 + r11 * i1 + r12 * i2, r20 * i0 + r21 * i1 + r22 * i2,
              r00 * i3 + r01 * i4 + r02 * i5, r10 * i3 + r11 * i4 + r12 * i5, r20 * i3 + r21 * i4 + r22 * i5)
        sw = (r00 * s0 + r01 * s1 + r02 * s2, r10 * s0 + r11 * s1 + r12 * s2, r20 * s0 + r21 * s1 + r22 * s2,
              r00 * s3 + r01 * s4 + r02 * s5, r10 * s3 + r11 * s4 + r12 * s5, r20 * s3 + r21 * s4 + r22 * s5)
        o.interaction_body[:] = (i0, i1, i2, i3, i4, i5)
        o.saturation_body[:] = (s0, s1, s2, s3, s4, s5)
        o.total_body[:] = (i0 + s0, i1 + s1, i2 + s2, i3 + s3, i4 + s4, i5 + s5)  # eq. (31)
        o.interaction_world[:] = iw
        o.saturation_world[:] = sw
        o.total_world[:] = [a + b for a, b in zip(iw, sw, strict=True)]
        return o
