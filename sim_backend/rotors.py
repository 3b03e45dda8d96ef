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

_any = np.logical_or.reduce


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
    """n_r rotors + n_r tilt servos, stepped at the physics rate."""

    def __init__(self, params: VehicleParams):
        n = params.n_rotors
        self.n = n
        self.T_min = params.T_min
        self.T_max = params.T_max
        self.tau_rotor = params.rotor_time_constant
        self.tau_tilt = params.tilt_time_constant
        self.rate_max = params.tilt_rate_max
        self.thrust = np.zeros(n)  # rotor thrust state [N]
        self.tilt = np.zeros(n)  # servo angle state [rad]
        self.thrust_sp = np.zeros(n)  # clipped, finite setpoints
        self.tilt_sp = np.zeros(n)
        self._buf = np.zeros(n)
        self._mask = np.zeros(n, dtype=bool)
        self._dt = math.nan  # dt the step constants below were computed for
        self._a_T = self._a_s = self._lim = self._neg_lim = 0.0
        self.stats = ClipStats(last_clipped_mask=(False,) * n)

    def reset(self, thrust: np.ndarray, tilt: np.ndarray) -> None:
        """Set states and setpoints (e.g. to a hover trim) without counting anything."""
        self.thrust_sp[:] = np.clip(thrust, self.T_min, self.T_max)
        self.tilt_sp[:] = tilt
        self.thrust[:] = self.thrust_sp
        self.tilt[:] = self.tilt_sp

    def write_setpoint(self, thrust: np.ndarray, tilt: np.ndarray) -> None:
        """Accept setpoints: non-finite elements rejected, thrust clipped, both reported in ``stats``."""
        s = self.stats
        s.commands += 1
        try:
            thrust = np.asarray(thrust, dtype=float).reshape(self.n)
            tilt = np.asarray(tilt, dtype=float).reshape(self.n)
        except (TypeError, ValueError):  # wrong shape / not numbers: reject the whole command
            thrust = np.full(self.n, np.nan)
            tilt = np.full(self.n, np.nan)
        buf, mask = self._buf, self._mask
        # the usual case, all finite, checked on floats; otherwise element-wise masks
        if all(map(math.isfinite, thrust.tolist())) and all(map(math.isfinite, tilt.tolist())):
            s.last_nonfinite = False
            fin_T = fin_a = None
            buf[:] = thrust
        else:
            fin_T = np.isfinite(thrust)
            fin_a = np.isfinite(tilt)
            s.last_nonfinite = not (fin_T.all() and fin_a.all())
            if s.last_nonfinite:
                s.nonfinite += 1
            np.copyto(buf, thrust, where=fin_T)
            np.copyto(buf, self.thrust_sp, where=~fin_T)
        np.less(buf, self.T_min, out=mask)
        mask |= buf > self.T_max
        s.last_thrust_clipped = bool(_any(mask))
        if s.last_thrust_clipped:
            s.thrust_clipped += 1
        s.last_clipped_mask = tuple(mask.tolist())
        np.maximum(buf, self.T_min, out=self.thrust_sp)  # = np.clip(buf, T_min, T_max)
        np.minimum(self.thrust_sp, self.T_max, out=self.thrust_sp)
        # continuous servos: an angle is kept as given (finite), wrapped into (-pi, pi]
        if fin_a is None:
            buf[:] = tilt
        else:
            np.copyto(buf, tilt, where=fin_a)
            np.copyto(buf, self.tilt_sp, where=~fin_a)
        self.tilt_sp[:] = self._nearest_branch(buf)

    def _nearest_branch(self, angle: np.ndarray) -> np.ndarray:
        """The angle equivalent to ``angle`` (mod 2 pi) closest to the servo angle (continuous servo)."""
        d = angle - self.tilt
        return self.tilt + np.arctan2(np.sin(d), np.cos(d))

    def step(self, dt: float) -> None:
        """Advance the rotor lags and the servo responses by dt (exact first-order discretisation)."""
        if dt != self._dt:  # the discretisation constants depend on dt only: computed once per dt
            self._dt = dt
            self._a_T = 1.0 - math.exp(-dt / self.tau_rotor) if self.tau_rotor > 0 else 1.0
            self._a_s = 1.0 - math.exp(-dt / self.tau_tilt) if self.tau_tilt > 0 else 1.0
            self._lim = self.rate_max * dt
            self._neg_lim = -self._lim
        buf = self._buf
        np.subtract(self.thrust_sp, self.thrust, out=buf)
        buf *= self._a_T
        self.thrust += buf  # stays within the clipped setpoints' hull
        np.subtract(self.tilt_sp, self.tilt, out=buf)
        buf *= self._a_s
        np.minimum(buf, self._lim, out=buf)
        np.maximum(buf, self._neg_lim, out=buf)
        self.tilt += buf
