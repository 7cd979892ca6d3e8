"""Adds an FR3 carrying a laparoscopic instrument to a MultibodyPlant (the per-arm building block).

Used by SimStation for the simulated plant and by the controllers for their own kinematic (control)
plant, so that both see exactly the same kinematics.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame, ModelInstanceIndex

from lapdrake.modeling import fr3
from lapdrake.modeling.instruments import INSTRUMENTS, InstrumentGeometry
from lapdrake.resources import model_file



@dataclasses.dataclass
class ArmHandles:
    """What the rest of lapdrake needs to know about one arm in a plant."""

    name: str
    arm: ModelInstanceIndex
    instrument: ModelInstanceIndex
    geometry: InstrumentGeometry
    base_frame: Frame
    flange_frame: Frame
    tip_frame: Frame
    board_frame: Frame
    arm_joint_names: tuple = tuple(f"fr3_joint{i}" for i in range(1, 8))

    def arm_position_indices(self, plant: MultibodyPlant) -> np.ndarray:
        return np.array([plant.GetJointByName(n, self.arm).position_start() for n in self.arm_joint_names])

    def arm_velocity_indices(self, plant: MultibodyPlant) -> np.ndarray:
        return np.array([plant.GetJointByName(n, self.arm).velocity_start() for n in self.arm_joint_names])

    def jaw_position_indices(self, plant: MultibodyPlant) -> np.ndarray:
        return np.array([plant.GetJointByName(n, self.instrument).position_start()
                         for n in ("jaw_a_joint", "jaw_b_joint")])


def add_arm_with_instrument(plant: MultibodyPlant, name: str, X_WB: RigidTransform,
                            instrument: str) -> ArmHandles:
    """Adds model instances `{name}::fr3` welded at X_WB and `{name}::{instrument}` on its flange."""
    geometry = INSTRUMENTS[instrument]
    parser = Parser(plant, name)
    arm = parser.AddModels(str(model_file("fr3", "fr3.sdf")))[0]
    inst = parser.AddModels(str(model_file("instruments", f"{instrument}.sdf")))[0]
    base = plant.GetFrameByName("fr3_link0", arm)
    flange = plant.GetFrameByName("fr3_flange", arm)
    plant.WeldFrames(plant.world_frame(), base, X_WB)
    plant.WeldFrames(flange, plant.GetFrameByName("instrument_body", inst), RigidTransform())
    return ArmHandles(name=name, arm=arm, instrument=inst, geometry=geometry, base_frame=base,
                      flange_frame=flange, tip_frame=plant.GetFrameByName("tip", inst),
                      board_frame=plant.GetFrameByName("logger_board", inst))


def q_limits():
    return fr3.Q_MIN.copy(), fr3.Q_MAX.copy()
