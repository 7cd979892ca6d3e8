"""What one seed draws of the simulated scene: the one sampling that station, plan and placement share.

An animal differs from the next in where its appendix lies and how it is turned, where the surgeon
placed the trocars on its abdominal wall, and how the instruments were first put through them. The
SimStation's `randomization:` section (stations.config.RandomizationConfig) gives the ranges; a seed
draws one scene:

    appendix: base centre p_WA (x, y), yaw about world z, Young's modulus      (as before issue 21)
    trocars:  each arm's remote centre of motion p_WT moved in x, y, z         (0 in diagrams/sim.yaml)
    start:    each arm's start roll, depression and insertion depth moved      (0 in diagrams/sim.yaml)

`draw_scene(config, rig, seed)` is the only place these numbers are drawn. The SimStation builds from it
(sim_station.add_sim_station: the plant, its trocar ports, the start IK, and the rig the control stack
reads); the scripted surgeon plans from what the station built; `lapdrake sim-driver`'s Placement and
the hardware side's `placement_for_seed` read the same draw without building anything.

The appendix draws come first from `default_rng(seed)`, in the order they always have (x, y, yaw,
modulus), so a scenario with the default ranges builds the scenes it built before. The trocar and start
draws come from their own stream (`default_rng([seed, SCENE_STREAM])`), every one drawn whatever its
range, so a range set to zero changes no other draw.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from lapdrake.contract import ARMS

# The second stream's key (any constant: a seed's trocar and start draws are independent of its appendix's).
SCENE_STREAM = 21


@dataclasses.dataclass(frozen=True)
class ArmStart:
    """An arm's start about its trocar: roll, depression, insertion depth (the heading points at the site)."""

    roll_rad: float
    depression_rad: float
    depth_m: float


@dataclasses.dataclass(frozen=True)
class SceneDraw:
    seed: int
    appendix_xyz: tuple          # p_WA: the appendix base centre, world frame (m)
    appendix_yaw_rad: float      # about world z
    youngs_modulus_pa: float
    trocar_xyz: dict             # arm -> p_WT (m), world frame
    start: dict                  # arm -> ArmStart

    def rig(self, rig):
        """`rig` (a stations.rig.Rig) with this scene's trocars: what the control stack's RCM reads."""
        arms = {arm: dataclasses.replace(a, p_WT=np.asarray(self.trocar_xyz[arm], float)) for arm, a in rig.arms.items()}
        return dataclasses.replace(rig, arms=arms)


def draw_scene(config, rig, seed: int) -> SceneDraw:
    """The scene `seed` draws for a SimStation `config` (stations.config.SimStation) on `rig` (its
    resolved Rig: the nominal trocars the draws move)."""
    a, r = config.appendix, config.randomization
    rng = np.random.default_rng(seed)
    xyz = np.array(a.base_xyz, float)
    yaw = float(a.yaw_rad)
    E = float(a.youngs_modulus_pa)
    if r.enabled:
        xyz[:2] += rng.uniform(-r.appendix_xy_m, r.appendix_xy_m, 2)
        yaw += rng.uniform(-r.appendix_yaw_rad, r.appendix_yaw_rad)
        E = float(rng.uniform(*r.youngs_modulus_range_pa))
    scene = np.random.default_rng([int(seed), SCENE_STREAM])
    trocars, start = {}, {}
    for arm in ARMS:
        u_trocar = scene.uniform(-1.0, 1.0, 3)
        u_start = scene.uniform(-1.0, 1.0, 3)
        p_WT = np.array(rig.arms[arm].p_WT, float)
        cfg = getattr(config, arm)
        roll, depression, depth = cfg.initial_roll_rad, cfg.initial_depression_rad, cfg.initial_depth_m
        if r.enabled:
            p_WT = p_WT + u_trocar * np.array([r.trocar_xy_m, r.trocar_xy_m, r.trocar_z_m])
            roll += u_start[0] * r.start_roll_rad
            depression += u_start[1] * r.start_depression_rad
            depth += u_start[2] * r.start_depth_m
        trocars[arm] = tuple(map(float, p_WT))
        start[arm] = ArmStart(float(roll), float(depression), float(depth))
    return SceneDraw(seed=int(seed), appendix_xyz=tuple(map(float, xyz)), appendix_yaw_rad=float(yaw),
                     youngs_modulus_pa=E, trocar_xyz=trocars, start=start)
