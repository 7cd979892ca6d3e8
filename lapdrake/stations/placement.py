"""Where the sim-driver's rig was placed: the appendix pose and the arms' start, from its seed.

`lapdrake sim-driver` builds a SimStation with a seed; the seed draws the scene (lapdrake.stations.
scene_draw.draw_scene: the appendix pose and stiffness, the trocars, the instruments' start) and the arms
start through their trocars pointing at the appendix. On the rig a surgeon places the instruments and
sees the appendix; against the sim-driver the hardware side needs the same knowledge for `--driver
scripted`, and takes it from the seed (the same draw, `placement_for_seed`) or from the JSON the
sim-driver writes (`Placement.to_json`). Its rig must then have the scene's trocars (`rig_config`). The scripted
surgeon then plans from it exactly as it does in simulation with that seed (`plan_from_placement`).
It is what a surgeon knows, never read back from the simulator while running.
"""

from __future__ import annotations

import copy
import dataclasses
import json

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from lapdrake.contract import ARMS
from lapdrake.stations.config import SimStation
from lapdrake.stations.rig import Rig


@dataclasses.dataclass(frozen=True)
class Placement:
    seed: int
    appendix_xyz: tuple          # p_WA: the appendix base centre, world frame (m)
    appendix_yaw_rad: float      # +x of the appendix frame A along the appendix, about world z
    appendix_radius_m: float
    appendix_length_m: float
    appendix_youngs_modulus_pa: float
    q0: dict                     # arm -> the 7 start joint positions (rad)
    initial_roll_rad: dict       # arm -> the instrument's start roll about its shaft (rad)
    trocar_xyz: dict | None = None   # arm -> p_WT (m); None (a placement written before issue 21): the rig's

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self))

    @staticmethod
    def from_json(text: str) -> "Placement":
        d = json.loads(text)
        trocars = d.get("trocar_xyz")
        return Placement(seed=int(d["seed"]), appendix_xyz=tuple(d["appendix_xyz"]),
                         appendix_yaw_rad=float(d["appendix_yaw_rad"]), appendix_radius_m=float(d["appendix_radius_m"]),
                         appendix_length_m=float(d["appendix_length_m"]),
                         appendix_youngs_modulus_pa=float(d["appendix_youngs_modulus_pa"]),
                         q0={arm: tuple(map(float, d["q0"][arm])) for arm in ARMS},
                         initial_roll_rad={arm: float(d["initial_roll_rad"][arm]) for arm in ARMS},
                         trocar_xyz=None if trocars is None else {arm: tuple(map(float, trocars[arm])) for arm in ARMS})

    def appendix(self):
        """The AppendixInstance the plan reads (pose and size)."""
        from lapdrake.stations.sim_station import AppendixInstance
        return AppendixInstance(X_WA=RigidTransform(RollPitchYaw(0.0, 0.0, self.appendix_yaw_rad),
                                                    np.asarray(self.appendix_xyz, float)),
                                radius_m=self.appendix_radius_m, length_m=self.appendix_length_m,
                                youngs_modulus_pa=self.appendix_youngs_modulus_pa)

    def rig(self, rig: Rig) -> Rig:
        """`rig` with this placement's trocars (the sim-driver's scene), if it names them."""
        if self.trocar_xyz is None:
            return rig
        arms = {arm: dataclasses.replace(a, p_WT=np.asarray(self.trocar_xyz[arm], float)) for arm, a in rig.arms.items()}
        return dataclasses.replace(rig, arms=arms)

    def rig_config(self, config):
        """A scenario's `rig:` section (stations.config.RigConfig) with this placement's trocars: the rig
        the hardware side's control stack must read against a sim-driver whose scene moved them."""
        config = copy.deepcopy(config)
        if self.trocar_xyz is not None:
            for arm in ARMS:
                getattr(config, arm).trocar_xyz = [float(v) for v in self.trocar_xyz[arm]]
        return config


def placement_of(config: SimStation, scene, appendix, q0: dict) -> Placement:
    """The Placement of a SimStation built from `scene` (a scene_draw.SceneDraw): its AppendixInstance
    and start configuration."""
    X = appendix.X_WA
    return Placement(seed=int(scene.seed), appendix_xyz=tuple(map(float, X.translation())),
                     appendix_yaw_rad=float(RollPitchYaw(X.rotation()).yaw_angle()),
                     appendix_radius_m=float(appendix.radius_m), appendix_length_m=float(appendix.length_m),
                     appendix_youngs_modulus_pa=float(appendix.youngs_modulus_pa),
                     q0={arm: tuple(map(float, q0[arm])) for arm in ARMS},
                     initial_roll_rad={arm: float(scene.start[arm].roll_rad) for arm in ARMS},
                     trocar_xyz={arm: tuple(map(float, scene.trocar_xyz[arm])) for arm in ARMS})


def placement_for_seed(config: SimStation, rig: Rig, seed: int) -> Placement:
    """The Placement `make_sim_station(config, rig, seed)` builds, without building it: the same draw
    (scene_draw.draw_scene) and the same start IK (sim_station.initial_configuration)."""
    from lapdrake.stations.scene_draw import draw_scene
    from lapdrake.stations.sim_station import appendix_of, initial_configuration

    scene = draw_scene(config, rig, seed)
    appendix = appendix_of(config, scene)
    return placement_of(config, scene, appendix, initial_configuration(config, scene.rig(rig), scene, appendix))


def plan_from_placement(placement: Placement, rig: Rig, surgeon_config, duration_s: float):
    """The scripted surgeon's plan for this placement: what lapdrake.builder plans in simulation with the
    same seed (the same appendix, trocars, start tips and random draws)."""
    from lapdrake.modeling.instruments import INSTRUMENTS
    from lapdrake.stations.sim_station import SUPPORT_TOP_Z
    from lapdrake.surgeon_plan import plan_appendectomy

    rig = placement.rig(rig)
    kinematics = rig.kinematics
    start = {arm: (kinematics[arm].tip_pose(np.asarray(placement.q0[arm], float)).translation(),
                   placement.initial_roll_rad[arm]) for arm in ARMS}
    jaw_half_lengths = {arm: INSTRUMENTS[rig.arms[arm].instrument].jaw_length_m / 2 for arm in ARMS}
    return plan_appendectomy(placement.appendix(), rig.trocars, start, surgeon_config, duration_s,
                             np.random.default_rng(placement.seed + 7919), jaw_half_lengths, bed_z=SUPPORT_TOP_Z)
