"""Shared helpers: the master core in closed loop with the simulated arm (lockstep, 1 kHz)."""

from __future__ import annotations

import numpy as np
import pytest

from master_station.core import MasterCore, MasterCoreParams
from sim_backend.master_arm_sim import MasterArmSim, MasterArmSimParams
from sim_backend.operator import OperatorHand


class Loop:
    def __init__(self, hand: OperatorHand | None = None, core_params: MasterCoreParams | None = None, **sim_kw):
        self.core = MasterCore(core_params)
        self.sim = MasterArmSim(MasterArmSimParams(**sim_kw), hand=hand)
        self.out = None

    def run(
        self,
        seconds: float,
        feedback_world=None,
        feedback_age: float = 0.0,
        engage=None,
        mode=None,
        record=None,
    ):
        n = int(round(seconds / self.core.dt))
        for _ in range(n):
            js = self.sim.read_state()
            self.out = self.core.step(js, feedback_world, feedback_age, engage=engage, mode=mode)
            self.sim.write_torque(self.out.tau)
            self.sim.step()
            if record is not None:
                record(self)
        return self.out

    def handle_offset(self) -> np.ndarray:
        """True handle position minus the neutral p_0 [m]."""
        return self.sim.truth()["p_handle"] - self.core.admittance.p0


@pytest.fixture
def make_loop():
    return Loop
