"""Rotor and tilt-servo actuator models with hard limits and clipping counters.

Rotors: the setpoint is clipped to [T_min, T_max], then the thrust follows it with a first-order
lag (``rotor_time_constant``). Tilt servos: the setpoint passes a first-order response
(``tilt_time_constant``) whose rate is limited to ``tilt_rate_max``. A non-finite setpoint element
is rejected: that actuator keeps its last finite setpoint and the rejection is counted.
The actuator states are what an ESC / servo would report as feedback.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from aerial_station.vehicle import VehicleParams


@dataclass
class ClipStats:
    """Counters of setpoints the actuators could not honour (since construction or reset)."""

    commands: int = 0  # write_setpoint calls
    thrust_clipped: int = 0  # commands with at least one thrust outside [T_min, T_max]
    nonfinite: int = 0  # commands with at least one NaN/inf element (or malformed: all rejected)
    last_thrust_clipped: bool = False  # the latest command had a thrust clipped
    last_nonfinite: bool = False  # the latest command had a non-finite element
    last_clipped_mask: tuple[bool, ...] = ()  # which rotors were clipped in the latest command


class ActuatorBank:
    """n_r rotors + n_r tilt servos, stepped at the physics rate.

    ``thrust`` / ``tilt`` (and the setpoints) are the two rows of one (2, n_r) array each, so a physics
    step is a handful of whole-array operations; setpoints are checked on Python floats (200 Hz)."""

    def __init__(self, params: VehicleParams):
        n = params.n_rotors
        self.n = n
        self.T_min = float(params.T_min)
        self.T_max = float(params.T_max)
        self.tau_rotor = params.rotor_time_constant
        self.tau_tilt = params.tilt_time_constant
        self.rate_max = params.tilt_rate_max
        self._x = np.zeros((2, n))  # [thrust; tilt] states
        self._sp = np.zeros((2, n))  # [thrust; tilt] clipped, finite setpoints
        self.thrust, self.tilt = self._x  # rotor thrust state [N], servo angle state [rad] (row views)
        self.thrust_sp, self.tilt_sp = self._sp
        self._d = np.zeros((2, n))  # step increments (scratch)
        self._d_tilt = self._d[1]
        self._dt = math.nan  # dt the step constants below were computed for
        self._alpha = np.zeros((2, 1))  # [a_T; a_s] first-order gains for that dt
        self._lim = self._neg_lim = 0.0
        self.stats = ClipStats(last_clipped_mask=(False,) * n)

    def reset(self, thrust: np.ndarray, tilt: np.ndarray) -> None:
        """Set states and setpoints (e.g. to a hover trim) without counting anything."""
        self.thrust_sp[:] = np.clip(thrust, self.T_min, self.T_max)
        self.tilt_sp[:] = tilt
        self._x[:] = self._sp

    def write_setpoint(self, thrust: np.ndarray, tilt: np.ndarray) -> None:
        """Accept setpoints: non-finite elements rejected, thrust clipped, both reported in ``stats``."""
        s = self.stats
        s.commands += 1
        n = self.n
        try:
            Tl = _floats(thrust, n)
            al = _floats(tilt, n)
        except (TypeError, ValueError):  # wrong shape / not numbers: reject the whole command
            Tl = al = [math.nan] * n
        fin = math.isfinite
        if all(map(fin, Tl)) and all(map(fin, al)):  # the usual case
            s.last_nonfinite = False
        else:  # a non-finite element keeps that actuator's last finite setpoint
            s.last_nonfinite = True
            s.nonfinite += 1
            Tl = [x if fin(x) else old for x, old in zip(Tl, self.thrust_sp.tolist(), strict=True)]
            al = [x if fin(x) else old for x, old in zip(al, self.tilt_sp.tolist(), strict=True)]
        lo, hi = self.T_min, self.T_max
        mask = tuple([x < lo or x > hi for x in Tl])
        s.last_thrust_clipped = True in mask
        if s.last_thrust_clipped:
            s.thrust_clipped += 1
        s.last_clipped_mask = mask
        self.thrust_sp[:] = [min(max(x, lo), hi) for x in Tl]  # = np.clip(thrust, T_min, T_max)
        # continuous servos: an angle is kept as given (finite), wrapped into (-pi, pi] about the servo
        # angle: the equivalent angle (mod 2 pi) closest to it
        sin, cos, atan2 = math.sin, math.cos, math.atan2
        self.tilt_sp[:] = [x + atan2(sin(d := a - x), cos(d)) for a, x in zip(al, self.tilt.tolist(), strict=True)]

    def step(self, dt: float) -> None:
        """Advance the rotor lags and the servo responses by dt (exact first-order discretisation)."""
        if dt != self._dt:  # the discretisation constants depend on dt only: computed once per dt
            self._dt = dt
            self._alpha[0, 0] = 1.0 - math.exp(-dt / self.tau_rotor) if self.tau_rotor > 0 else 1.0
            self._alpha[1, 0] = 1.0 - math.exp(-dt / self.tau_tilt) if self.tau_tilt > 0 else 1.0
            self._lim = self.rate_max * dt
            self._neg_lim = -self._lim
        d, dt_ = self._d, self._d_tilt
        np.subtract(self._sp, self._x, out=d)
        d *= self._alpha  # thrust stays within the clipped setpoints' hull
        np.minimum(dt_, self._lim, out=dt_)  # servo rate limit
        np.maximum(dt_, self._neg_lim, out=dt_)
        self._x += d


def _floats(x: np.ndarray, n: int) -> list[float]:
    """x as a list of n floats (raises TypeError / ValueError if it is not n numbers)."""
    if type(x) is np.ndarray and x.dtype == np.float64 and x.shape == (n,):
        return x.tolist()
    return np.asarray(x, dtype=float).reshape(n).tolist()
