"""Pluggable tilt-servo interface, separate from the autopilot link.

Stock PX4 cannot drive the arm-tilt servos at control rate over MAVLink (its offboard interfaces
carry an attitude + thrust, not per-servo positions; SET_ACTUATOR_CONTROL_TARGET is ignored from
PX4 1.14 on). On the vehicle the tilts go through their own bus (e.g. a Dynamixel chain from the
companion computer). The PX4 backend only calls this interface; implementations:

* :class:`NullTiltActuator` - no servo link: commands are dropped, feedback is NaN (unhealthy).
* :class:`LoopbackTiltActuator` - feedback = last command (for the emulator, tests, bench).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class TiltActuator(Protocol):
    def write(self, tilt: np.ndarray) -> None:
        """Send tilt angle setpoints [rad] (non-blocking)."""
        ...

    def read(self) -> np.ndarray:
        """Latest measured tilt angles [rad] (NaN when unknown)."""
        ...

    def close(self) -> None:
        """Release the bus. Never raises."""
        ...


class NullTiltActuator:
    """No tilt servos connected."""

    def __init__(self, n: int = 6):
        self._nan = np.full(n, np.nan)

    def write(self, tilt: np.ndarray) -> None:
        return None

    def read(self) -> np.ndarray:
        return self._nan.copy()

    def close(self) -> None:
        return None


class LoopbackTiltActuator:
    """Feedback equals the last command, clipped to +-limit [rad]."""

    def __init__(self, n: int = 6, limit: float = np.pi / 2):
        self._tilt = np.zeros(n)
        self._limit = float(limit)
        self.writes = 0

    def write(self, tilt: np.ndarray) -> None:
        t = np.asarray(tilt, dtype=float)
        if t.shape == self._tilt.shape and np.all(np.isfinite(t)):
            self._tilt = np.clip(t, -self._limit, self._limit)
            self.writes += 1

    def read(self) -> np.ndarray:
        return self._tilt.copy()

    def close(self) -> None:
        return None
