"""The `station` section of a scenario: what each station is built from (loaded by lapdrake.scenario)."""

import dataclasses


@dataclasses.dataclass
class ArmConfig:
    instrument: str = "grasper"
    base_xyz: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    base_yaw_rad: float = 0.0
    trocar_xyz: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.12])
    # Initial trocar coordinates [roll, depression, depth]; heading points at the appendix.
    initial_roll_rad: float = 0.0
    initial_depression_rad: float = 0.75
    initial_depth_m: float = 0.09
    q_nominal: list[float] = dataclasses.field(
        default_factory=lambda: [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])


@dataclasses.dataclass
class AppendixConfig:
    base_xyz: list[float] = dataclasses.field(default_factory=lambda: [-0.025, 0.0, 0.0042])
    yaw_rad: float = 0.0
    radius_m: float = 0.004
    length_m: float = 0.05
    rings: int = 1
    sectors: int = 8
    layers: int = 8
    youngs_modulus_pa: float = 20e3
    poissons_ratio: float = 0.45
    mass_density_kg_m3: float = 1050.0
    stiffness_damping_s: float = 0.02
    resolution_hint_m: float = 0.004


@dataclasses.dataclass
class CameraConfig:
    enabled: bool = True
    xyz: list[float] = dataclasses.field(default_factory=lambda: [0.11, -0.0, 0.11])
    target_xyz: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.005])
    width: int = 320
    height: int = 192
    fov_y_rad: float = 1.0
    rate_hz: float = 30.0
    capture_latency_ms: float = 55.0


@dataclasses.dataclass
class RandomizationConfig:
    enabled: bool = True
    appendix_xy_m: float = 0.003
    appendix_yaw_rad: float = 0.12
    youngs_modulus_range_pa: list[float] = dataclasses.field(default_factory=lambda: [12e3, 30e3])


@dataclasses.dataclass
class SimStationConfig:
    time_step_s: float = 0.002
    contact_approximation: str = "sap"
    command_period_s: float = 0.01    # the driver interpolates position commands over this period
    left: ArmConfig = dataclasses.field(default_factory=lambda: ArmConfig(instrument="grasper"))
    right: ArmConfig = dataclasses.field(default_factory=lambda: ArmConfig(instrument="dissector"))
    appendix: AppendixConfig = dataclasses.field(default_factory=AppendixConfig)
    camera: CameraConfig = dataclasses.field(default_factory=CameraConfig)
    randomization: RandomizationConfig = dataclasses.field(default_factory=RandomizationConfig)
    logger_generation: str = "invivo"
    # How often the logger model releases the packets that have reached the host (their stamps are
    # exact whatever this is; it only batches the Python work).
    logger_update_period_s: float = 0.01
    # The FR3's internal 1 kHz joint position loop, as implicit PD. Doubled from 8e4/4e4 (kd × √2, the
    # same damping ratio): the peak RCM error under the grasp-and-lift load fell from 0.112 to 0.058 mm.
    arm_kp: list[float] = dataclasses.field(
        default_factory=lambda: [1.6e5, 1.6e5, 1.6e5, 1.6e5, 8e4, 8e4, 8e4])
    arm_kd: list[float] = dataclasses.field(
        default_factory=lambda: [622.0, 622.0, 537.0, 537.0, 255.0, 255.0, 255.0])
    jaw_kp: float = 2e4
    jaw_kd: float = 40.0
