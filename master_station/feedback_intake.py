"""Feedback intake: the latest w_filt from the aerial station, age-checked, ramped, clamped (DESIGN 6).

- A sample is ``(w_world, age)``: the newest feedback wrench [f; tau] in W and how old it is [s].
  ``None`` means "nothing new": the stored sample keeps ageing by the period.
- Non-finite (or wrongly shaped) samples are rejected, counted, and treated as missing. A sample
  with a non-finite or negative age (``inf`` = nothing ever received) is missing, not counted.
- Age <= timeout: full value. Age > timeout: scaled by 1 - (age - timeout) / ramp_time, reaching
  zero after ``ramp_time`` and staying there (never keeps pushing the last value).
- The force and torque norms are clamped to what the hand may feel (direction kept), and the
  result is rotated into the operator frame: w_O = blockdiag(R_WO^T, R_WO^T) w_world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from teleop.config import doc

from .core_kernels import feedback_accept, feedback_wrench

_F64 = np.dtype(np.float64)


@dataclass(frozen=True)
class FeedbackParams:
    timeout: float = field(default=0.1, metadata=doc("feedback older than this starts ramping to zero [s]"))
    ramp_time: float = field(default=0.2, metadata=doc("time from full feedback to zero once stale [s]"))
    force_max: float = field(default=8.0, metadata=doc("max feedback force the hand may feel [N]"))
    torque_max: float = field(default=0.6, metadata=doc("max feedback torque the hand may feel [N m]"))
    gain: float = field(default=1.0, metadata=doc("overall feedback scale (0 disables haptics) [-]"))


class FeedbackIntake:
    """Scale / clamp / rotation: ``core_kernels.feedback_wrench``; the age logic stays here (scalars)."""

    def __init__(self, params: FeedbackParams, R_world_operator: np.ndarray, dt: float) -> None:
        self.params = params
        self.R_OW = np.array(R_world_operator, dtype=float).T
        if self.R_OW.shape != (3, 3):
            raise ValueError("R_world_operator must be 3 x 3")
        self.dt = float(dt)
        self._par = np.zeros(12)
        self._par[0:2] = (params.force_max, params.torque_max)
        self._par[2:11] = self.R_OW.ravel()
        self._par[11] = float(np.array_equal(self.R_OW, np.eye(3)))
        self._st = np.zeros(12)
        self.w_world = self._st[0:6]  # last accepted sample, W
        self.age = np.inf  # its age [s]
        self.scale = 0.0  # current staleness scale in [0, 1]
        self.rejected = 0  # count of non-finite / malformed samples
        self.w_O = self._st[6:12]  # output: w_filt in O, ramped and clamped [N, N m]
        feedback_wrench(1.0, self._par, self._st.copy())  # compile / load now
        feedback_accept(np.zeros(6), self._st.copy())

    def reset(self) -> None:
        self.w_world[:] = 0.0
        self.age = np.inf
        self.w_O[:] = 0.0

    def intake(self, w_world: np.ndarray | None, age: float = 0.0) -> float:
        """Take the newest sample (or None), age the stored one, and return the factor k = scale * gain
        that ``feedback_wrench`` applies (updates ``scale``)."""
        accepted = False
        if w_world is not None:
            w = w_world if type(w_world) is np.ndarray and w_world.dtype == _F64 else np.asarray(
                w_world, dtype=float)
            if not (math.isfinite(age) and age >= 0.0):
                pass  # no valid stamp (e.g. inf = never received): missing, not malformed
            # stored iff its sum is finite (iff every element is; huge finite values overflowing are rejected too)
            elif w.shape == (6,) and feedback_accept(w if w.flags.c_contiguous and w.flags.writeable
                                                     else np.array(w, dtype=float), self._st):
                self.age = float(age)
                accepted = True
            else:
                self.rejected += 1
        if not accepted:
            self.age += self.dt
        pr = self.params
        over = self.age - pr.timeout
        if over <= 0.0:
            self.scale = 1.0
        elif pr.ramp_time > 0.0:
            self.scale = max(0.0, 1.0 - over / pr.ramp_time)
        else:
            self.scale = 0.0
        return self.scale * pr.gain

    def update(self, w_world: np.ndarray | None, age: float = 0.0) -> np.ndarray:
        """Take the newest sample (or None) and return w_filt in O (a live buffer)."""
        feedback_wrench(self.intake(w_world, age), self._par, self._st)
        return self.w_O
