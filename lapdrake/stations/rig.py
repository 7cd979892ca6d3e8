"""The rig as the control stack reads it: the scenario's `rig:` section resolved to numbers and frames.

`resolve_rig` fills what the section leaves open (the instrument model's shaft length, the logger
generation's IMU mount, the simulated board ids); a station may override what it knows better (a
recording names the generation, shaft lengths and mount it was made with). The RCM kinematics of each
arm are built once here and shared by the station's build-time IK and the control stack.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from lapdrake.contract import ARMS, ScenarioError  # noqa: F401 (ScenarioError: importable from here as before)
from lapdrake.modeling.instruments import INSTRUMENTS
from lapdrake.stations.config import ArmRig, RigConfig


def base_pose(arm: ArmRig) -> RigidTransform:
    """X_WB of an arm's FR3 base."""
    return RigidTransform(RollPitchYaw(0, 0, arm.base_yaw_rad), arm.base_xyz)


def sim_board_id(arm: str) -> str:
    """The id of a simulated instrument logger board (recorded with its streams)."""
    return f"sim_{arm}"


@dataclasses.dataclass(frozen=True)
class RigArm:
    name: str
    instrument: str
    X_WB: RigidTransform          # FR3 base in the world
    p_WT: np.ndarray              # trocar (remote centre of motion) in the world
    shaft_length_m: float         # ℓ, logger board to tip
    board_id: str


@dataclasses.dataclass(frozen=True)
class Rig:
    logger_generation: str
    imu_mount_roll_rad: float
    arms: dict                    # arm name -> RigArm, in contract.ARMS order

    @property
    def trocars(self) -> dict:
        return {arm: self.arms[arm].p_WT for arm in ARMS}

    @property
    def shaft_lengths_m(self) -> tuple:
        return tuple(float(self.arms[arm].shaft_length_m) for arm in ARMS)

    @functools.cached_property
    def kinematics(self) -> dict:
        """arm -> RcmKinematics (its own control plant: one arm and its instrument)."""
        from lapdrake.systems.control.rcm_kinematics import RcmKinematics
        return {arm: RcmKinematics.build(arm, a.X_WB, a.instrument, a.p_WT) for arm, a in self.arms.items()}


def resolve_rig(config: RigConfig, *, generation: str | None = None, imu_mount_roll_rad: float | None = None,
                shaft_length_m: dict | None = None, board_ids: dict | None = None) -> Rig:
    """The rig of `config`, with what a station knows better (a recording's own values) taking precedence."""
    from lapdrake.logger.params import load_logger_params

    generation = generation or config.logger_generation
    if imu_mount_roll_rad is None:
        imu_mount_roll_rad = config.imu_mount_roll_rad
    if imu_mount_roll_rad is None:
        imu_mount_roll_rad = float(load_logger_params(generation=generation).imu.mount_roll_rad)
    arms = {}
    for arm in ARMS:
        cfg: ArmRig = getattr(config, arm)
        if cfg.instrument not in INSTRUMENTS:
            raise ScenarioError(f"scenario key `rig.{arm}.instrument` = {cfg.instrument!r} must be one of "
                                f"{tuple(INSTRUMENTS)}")
        ell = (shaft_length_m or {}).get(arm)
        if ell is None:
            ell = cfg.shaft_length_m if cfg.shaft_length_m is not None else INSTRUMENTS[cfg.instrument].board_to_tip_m
        board = (board_ids or {}).get(arm) or cfg.board_id or sim_board_id(arm)
        arms[arm] = RigArm(name=arm, instrument=cfg.instrument, X_WB=base_pose(cfg),
                           p_WT=np.array(cfg.trocar_xyz, float), shaft_length_m=float(ell), board_id=str(board))
    return Rig(logger_generation=generation, imu_mount_roll_rad=float(imu_mount_roll_rad), arms=arms)
