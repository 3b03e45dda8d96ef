"""Typed configuration of the simulated vehicle: true-model mismatch, sensors, initial state.

The controller loads the nominal :class:`VehicleParams` (aerial_station/vehicles/*.toml); the
simulator flies :func:`true_params` of it, perturbed by :class:`MismatchConfig`. Scenario files keep
this under their ``[sim]`` table (other tables belong to other components and are ignored here).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from aerial_station.vehicle import VehicleParams
from sim_backend import vehicle_kernels
from teleop import config as cfg
from teleop.config import doc


@dataclass(frozen=True)
class MismatchConfig:
    """How the simulated (true) vehicle differs from the nominal model the controller uses."""

    mass_scale: float = field(default=1.0, metadata=doc("true mass / nominal mass"))
    inertia_scale: tuple[float, float, float] = field(
        default=(1.0, 1.0, 1.0), metadata=doc("true / nominal principal inertia, per axis")
    )
    com_offset_body: tuple[float, float, float] = field(
        default=(0.0, 0.0, 0.0), metadata=doc("true CoM position in B1 (nominal: origin) [m]")
    )
    thrust_scale: float = field(default=1.0, metadata=doc("true thrust / commanded thrust (coefficient)"))
    battery_sag_per_min: float = field(
        default=0.0, metadata=doc("fractional loss of real thrust per minute of flight [1/min]")
    )
    battery_sag_floor: float = field(default=0.8, metadata=doc("lowest battery thrust factor"))

    def __post_init__(self) -> None:
        if self.mass_scale <= 0 or min(self.inertia_scale) <= 0 or self.thrust_scale <= 0:
            raise ValueError("mismatch scales must be positive")
        if self.battery_sag_per_min < 0 or not 0 < self.battery_sag_floor <= 1:
            raise ValueError("battery_sag_per_min >= 0 and 0 < battery_sag_floor <= 1")

    def thrust_factor(self, t: float) -> float:
        """Real thrust per commanded rotor thrust at flight time t [s]: the thrust coefficient times the
        battery sag (:func:`sim_backend.vehicle_kernels.thrust_factor`, also called by the vehicle
        step with :meth:`thrust_factor_constants`)."""
        return vehicle_kernels.thrust_factor(float(t), *self.thrust_factor_constants())

    def thrust_factor_constants(self) -> tuple[float, float, float]:
        """(thrust_scale, battery_sag_per_min, battery_sag_floor) as floats."""
        return float(self.thrust_scale), float(self.battery_sag_per_min), float(self.battery_sag_floor)


@dataclass(frozen=True)
class SensorConfig:
    """Measurement model of the state estimate (mocap + IMU fusion); all noise white Gaussian."""

    position_std: float = field(default=0.0, metadata=doc("mocap position noise per axis [m]"))
    attitude_std: float = field(default=0.0, metadata=doc("mocap attitude noise per axis (rotvec) [rad]"))
    velocity_std: float = field(default=0.0, metadata=doc("linear velocity noise per axis [m/s]"))
    gyro_std: float = field(default=0.0, metadata=doc("gyro noise per axis [rad/s]"))
    latency: float = field(default=0.0, metadata=doc("measurement latency (age of the sample) [s]"))

    def __post_init__(self) -> None:
        if min(self.position_std, self.attitude_std, self.velocity_std, self.gyro_std, self.latency) < 0:
            raise ValueError("sensor noise and latency must be >= 0")


@dataclass(frozen=True)
class VehicleSimConfig:
    """Simulated vehicle: physics rate, seed, initial state, mismatch, sensors."""

    physics_rate_hz: float = field(default=1000.0, metadata=doc("physics integration rate [Hz]"))
    seed: int = field(default=0, metadata=doc("seed of every random stream in the vehicle sim"))
    p0_world: tuple[float, float, float] = field(
        default=(0.0, 0.0, 1.0), metadata=doc("initial position of B1 in W [m]")
    )
    rpy0_deg: tuple[float, float, float] = field(
        default=(0.0, 0.0, 0.0), metadata=doc("initial roll, pitch, yaw (R = Rz Ry Rx) [deg]")
    )
    v0_world: tuple[float, float, float] = field(
        default=(0.0, 0.0, 0.0), metadata=doc("initial linear velocity in W [m/s]")
    )
    omega0_body: tuple[float, float, float] = field(
        default=(0.0, 0.0, 0.0), metadata=doc("initial angular velocity in B1 [rad/s]")
    )
    start_hovering: bool = field(
        default=True, metadata=doc("rotors start at the nominal hover trim (else at rest, 0 N)")
    )
    hold_kp: float = field(default=4.0, metadata=doc("failsafe hold position gain [1/s^2]"))
    hold_kd: float = field(default=3.0, metadata=doc("failsafe hold velocity gain [1/s]"))
    hold_kR: float = field(default=40.0, metadata=doc("failsafe hold attitude gain [1/s^2]"))
    hold_kw: float = field(default=10.0, metadata=doc("failsafe hold angular rate gain [1/s]"))
    mismatch: MismatchConfig = field(default_factory=MismatchConfig, metadata=doc("true-model mismatch"))
    sensors: SensorConfig = field(default_factory=SensorConfig, metadata=doc("measurement model"))

    def __post_init__(self) -> None:
        if self.physics_rate_hz <= 0:
            raise ValueError("physics_rate_hz must be positive")


def true_params(nominal: VehicleParams, mismatch: MismatchConfig) -> VehicleParams:
    """The vehicle the simulator flies: nominal mass and inertia scaled by the mismatch."""
    inertia = tuple(i * s for i, s in zip(nominal.inertia, mismatch.inertia_scale, strict=True))
    return dataclasses.replace(nominal, mass=nominal.mass * mismatch.mass_scale, inertia=inertia)


def load_sim_config(path: str | Path | None = None, overrides: tuple[str, ...] = ()) -> VehicleSimConfig:
    """The ``[sim]`` table of a scenario file (overrides are relative to it, e.g. ``seed=3``)."""
    data = cfg.load_toml(path).get("sim", {}) if path is not None else {}
    cfg.apply_overrides(data, overrides)
    return cfg.from_dict(VehicleSimConfig, data, prefix="sim")
