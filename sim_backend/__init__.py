"""Simulation backend: the vehicle (pinocchio rigid body, rotors, tilt servos, sensors) and its
interaction world (contact surfaces, cart, plug, box, pulls, gusts), configured from scenario TOML.

``VehicleSim`` implements :class:`teleop.protocols.VehicleBackend`. The master-arm simulation and
operator-hand model live in ``master_arm_sim`` / ``operator``.
"""

from pathlib import Path

from sim_backend.vehicle_config import (
    MismatchConfig,
    SensorConfig,
    VehicleSimConfig,
    load_sim_config,
    true_params,
)
from sim_backend.vehicle_sim import FAULTS, SimTruth, VehicleSim
from sim_backend.world import World, WorldState
from sim_backend.world_config import WorldConfig, load_world_config

SCENARIO_DIR = Path(__file__).parent / "scenarios"  # packaged scenario files (*.toml)

__all__ = [
    "FAULTS",
    "SCENARIO_DIR",
    "MismatchConfig",
    "SensorConfig",
    "SimTruth",
    "VehicleSim",
    "VehicleSimConfig",
    "World",
    "WorldConfig",
    "WorldState",
    "load_sim_config",
    "load_world_config",
    "true_params",
]
