"""Wall-clock pacing of the simulators for the station processes.

A station never steps its backend: it reads state and writes commands, as with hardware. These
wrappers keep the VehicleBackend / MasterDevice interfaces and advance the wrapped simulator to the
current wall-clock time whenever the station reads, so physics runs at its own fixed step (1 kHz) in
step with real time, with no sim-only call in the station code.
"""

from __future__ import annotations

import time

import numpy as np

from teleop.protocols import ActuatorCommand, JointState, VehicleState


class PacedVehicleSim:
    """``fault``: optional (kind, at_s, duration_s) injected into the sim on schedule (fault drills)."""

    def __init__(self, sim, fault: tuple[str, float, float] | None = None) -> None:
        self.sim = sim
        self._t0 = time.monotonic()
        self._max_catchup_steps = 200  # after a stall, never simulate more than 0.2 s in one read
        self._fault = fault
        self._fault_on = False

    def _advance(self) -> None:
        target = time.monotonic() - self._t0
        behind = int((target - self.sim.t) / self.sim.dt)
        if behind > self._max_catchup_steps:  # the process was stalled: drop time rather than burst
            self._t0 += (behind - self._max_catchup_steps) * self.sim.dt
            target = time.monotonic() - self._t0
        self.sim.advance_to(target)

    def read_state(self) -> VehicleState:
        self._advance()
        if self._fault is not None:
            kind, at, dur = self._fault
            on = at <= self.sim.t < at + dur
            if on != self._fault_on:
                if on:
                    self.sim.inject_fault(kind)
                else:
                    self.sim.clear_fault()
                self._fault_on = on
        return self.sim.read_state()

    def write_command(self, cmd: ActuatorCommand) -> None:
        self.sim.write_command(cmd)

    def hold(self) -> None:
        self.sim.hold()

    def close(self) -> None:
        self.sim.close()


class PacedArmSim:
    def __init__(self, sim) -> None:
        self.sim = sim
        self._t0 = time.monotonic()

    def read_state(self) -> JointState:
        target = time.monotonic() - self._t0
        n = int((target - self.sim.t) / self.sim.params.dt)
        for _ in range(min(max(n, 0), 200)):
            self.sim.step()
        if n > 200:
            self._t0 += (n - 200) * self.sim.params.dt
        return self.sim.read_state()

    def write_torque(self, tau: np.ndarray) -> None:
        self.sim.write_torque(tau)

    def safe_stop(self) -> None:
        self.sim.safe_stop()

    def close(self) -> None:
        self.sim.close()
