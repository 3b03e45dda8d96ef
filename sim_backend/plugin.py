"""Factories the station CLIs find through entry points (the stations never import the sim):

- ``omniteleop.backends``: ``sim = sim_backend.plugin:make_vehicle_backend``
- ``omniteleop.devices``:  ``sim = sim_backend.plugin:make_master_device``

Scenario and operator-profile names resolve to the packaged files ``sim_backend/scenarios/NAME.toml``
and ``sim_backend/operators/NAME.toml``; a path to a TOML file works too.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from sim_backend.master_arm_sim import MasterArmSim, MasterArmSimParams
from sim_backend.operator import HandParams, OperatorHand
from sim_backend.paced import PacedArmSim, PacedVehicleSim
from sim_backend.vehicle_sim import VehicleSim
from teleop import config as cfg
from teleop.config import ConfigError, doc


def _resolve(kind: str, name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.exists():
        return p
    packaged = Path(str(resources.files("sim_backend") / kind / f"{name_or_path}.toml"))
    if packaged.exists():
        return packaged
    names = sorted(f.stem for f in packaged.parent.glob("*.toml"))
    raise ConfigError(f"unknown {kind[:-1]} {name_or_path!r} (known: {', '.join(names)})")


def scenario_path(name: str) -> Path:
    return _resolve("scenarios", name)


def operator_path(name: str) -> Path:
    return _resolve("operators", name)


def load_operator_profile(name: str) -> dict[str, Any]:
    return cfg.load_toml(operator_path(name))


@dataclass(frozen=True)
class SimBackendOptions:
    scenario: str = field(default="push_and_slide", metadata=doc("scenario name or TOML path ([sim], [world])"))
    overrides: tuple[str, ...] = field(default=(), metadata=doc("sim.* / world.* key=value overrides"))
    fault: Literal["", "nan_state", "lost", "frozen"] = field(
        default="", metadata=doc("fault injection for tests and drills: what the backend does at fault_at_s"))
    fault_at_s: float = field(default=0.0, metadata=doc("time after start of the injected fault [s]"))
    fault_duration_s: float = field(default=1e9, metadata=doc("how long the injected fault lasts [s]"))


def make_sim(vehicle, options: dict[str, Any]) -> VehicleSim:
    o = cfg.from_dict(SimBackendOptions, options, prefix="sim")
    sim_ov = tuple(s[4:] for s in o.overrides if s.startswith("sim."))
    world_ov = tuple(s[6:] for s in o.overrides if s.startswith("world."))
    bad = [s for s in o.overrides if not s.startswith(("sim.", "world."))]
    if bad:
        raise ConfigError(f"sim.overrides: {bad[0]!r} must start with sim. or world.")
    return VehicleSim.from_scenario(scenario_path(o.scenario), vehicle, sim_ov, world_ov)


def make_vehicle_backend(vehicle, options: dict[str, Any]) -> PacedVehicleSim:
    """Wall-clock-paced vehicle sim for ``teleop-aerial --backend sim``."""
    o = cfg.from_dict(SimBackendOptions, options, prefix="sim")
    fault = (o.fault, o.fault_at_s, o.fault_duration_s) if o.fault else None
    return PacedVehicleSim(make_sim(vehicle, options), fault=fault)


def make_arm(core_params, options: dict[str, Any], profile: dict[str, Any] | None) -> MasterArmSim:
    hand = OperatorHand(cfg.from_dict(HandParams, (profile or {}).get("hand", {}), prefix="hand"))
    params = cfg.from_dict(MasterArmSimParams, {"arm": cfg.to_dict(core_params.arm), **options}, prefix="sim")
    return MasterArmSim(params, hand)


def make_master_device(core_params, options: dict[str, Any], profile: dict[str, Any] | None) -> PacedArmSim:
    """Wall-clock-paced simulated leader arm (+ the profile's scripted hand) for ``--device sim``."""
    return PacedArmSim(make_arm(core_params, options, profile))
