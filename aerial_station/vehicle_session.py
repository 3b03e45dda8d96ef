"""Handing control to (and back from) the vehicle's autopilot, for the aerial station.

A backend that implements :class:`teleop.protocols.EngageableBackend` (PX4: OFFBOARD + arming) is
engaged explicitly and is *ready* only once its autopilot confirms it flies our setpoints; any other
backend (the simulator) is always ready and this module does nothing for it. The station stays
backend-agnostic: it asks ``ready()``, never for a mode name.

Engage sequence (as the station runs it, see ``AerialStation``):

    handover  ``backend.engage(arm=params.arm)``; wait until ``engage_status().ready`` (bounded by
              ``params.timeout_s``); xi_c = 0, and the core re-anchored at the measured pose every
              period, so no integral winds up on the ground and nothing jumps at the handover.
    takeoff   only if ready *and landed* and ``params.takeoff_height_m > 0``: climb the desired pose
              at ``takeoff_speed_mps`` to the height measured at the handover + ``takeoff_height_m``,
              then settle (``settle_s``); operator input ignored, zero feedback.
    engaged   the operator's twist; leaving it (disengage, HOLD acknowledged, engage aborted) calls
              ``backend.disengage()``: the autopilot's own hold, our setpoints dropped until the next
              engage.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from teleop.config import doc
from teleop.protocols import EngageableBackend, EngageStatus

# backend event kinds -> station Event severity (anything else is "info")
_SEVERITY = {"refused": "warning", "rejected": "warning", "watchdog": "warning", "exit": "warning",
             "statustext": "info", "lost": "error", "failed": "error", "error": "error"}
_ALWAYS_READY = EngageStatus(ready=True, armed=True, landed=False, detail="")


@dataclass(frozen=True)
class VehicleSessionParams:
    """How the station engages a backend whose autopilot must hand over control (PX4); unused for sim."""

    arm: bool = field(default=False, metadata=doc(
        "also arm when engaging (the backend arms only from a safe state: landed, OFFBOARD confirmed)"))
    timeout_s: float = field(default=10.0, metadata=doc("handover not confirmed within this -> engage aborted"))
    takeoff_height_m: float = field(default=0.0, metadata=doc(
        "engaged on the ground: climb this much before the operator gets control (0: no takeoff)"))
    takeoff_speed_mps: float = field(default=0.5, metadata=doc("climb rate of the takeoff [m/s]"))
    settle_s: float = field(default=1.0, metadata=doc("hover this long after the climb before handing over"))

    def __post_init__(self) -> None:
        if not (self.timeout_s > 0 and self.takeoff_height_m >= 0 and self.takeoff_speed_mps > 0
                and self.settle_s >= 0):
            raise ValueError("vehicle session: timeout and speed > 0, takeoff height and settle >= 0")


class VehicleSession:
    """The station's view of the backend's engage capability. No method raises."""

    def __init__(self, backend: Any, params: VehicleSessionParams) -> None:
        self.params = params
        self.engageable = isinstance(backend, EngageableBackend)
        self._be = backend if self.engageable else None
        self.last_refusal = ""

    def engage(self) -> str:
        """Ask for the handover; returns an error text ("" when requested)."""
        if self._be is None:
            return ""
        try:
            self._be.engage(arm=self.params.arm)
            return ""
        except Exception as exc:  # noqa: BLE001 - a failed request is data, the loop goes on
            return f"engage request failed: {exc!r}"

    def disengage(self) -> None:
        if self._be is None:
            return
        try:
            self._be.disengage()
        except Exception:  # noqa: BLE001 - the stop path never raises
            pass

    def status(self) -> EngageStatus:
        if self._be is None:
            return _ALWAYS_READY
        try:
            return self._be.engage_status()
        except Exception as exc:  # noqa: BLE001
            return EngageStatus(ready=False, detail=f"engage status unavailable: {exc!r}")

    def set_attitude(self, R_world_body_d: np.ndarray) -> None:
        if self._be is not None:
            try:
                self._be.set_attitude_target(R_world_body_d)
            except Exception:  # noqa: BLE001
                pass

    def events(self) -> list[tuple[str, str, str]]:
        """Backend events since the last call as (severity, code, text) for the station's Events."""
        if self._be is None:
            return []
        try:
            raw = self._be.drain_events()
        except Exception:  # noqa: BLE001
            return []
        out = []
        for e in raw:
            kind, text = str(getattr(e, "kind", "event")), str(getattr(e, "text", ""))
            if kind in ("refused", "failed"):
                self.last_refusal = text
            out.append((_SEVERITY.get(kind, "info"), f"vehicle.{kind}"[:64], text))
        return out
