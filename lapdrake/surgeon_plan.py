"""The scripted surgeon's plan: the four phases of the appendectomy as timed tip waypoints.

The plan is made once per episode from what a surgeon sees (the appendix pose) and the trocars, with
human-like variability drawn from a seeded generator: peak speeds up to `max_speed_m_s` (the in-vivo
demonstrations reach ~110 mm/s at p99), minimum-jerk segments, small physiological tremor (8–12 Hz).
Motions follow laparoscopic habit: approach along the shaft line (a pure depth change) and turn the jaw
closing axis across the appendix before closing.
"""

import dataclasses

import numpy as np

from lapdrake.geometry import rotation_from_trocar, trocar_from_rotation, trocar_from_tip_position, wrap_angle

UP = np.array([0.0, 0.0, 1.0])
# The plan aims the cut this far above its model of the lifted site (its open jaws press the site down).
CUT_AIM_ABOVE_SITE_M = 0.0012


@dataclasses.dataclass(frozen=True)
class Waypoint:
    time_s: float
    p_WE: np.ndarray
    roll: float
    jaw: float


@dataclasses.dataclass(frozen=True)
class CutReaim:
    """The surgeon's one look at the lifted cut site (`SurgeonConfig.cut_aim` "look"): at `look_s`, with
    the dissector paused 15 mm back on its shaft line, it sees the cut site `p_WS` and shifts the rest of
    the dissector's plan by p_WS − `p_WS_model` (the plan's model of the lifted site), blended in by a
    minimum-jerk ramp over the last approach segment [look_s, ramp_end_s]; the shifted target stays at or
    above `min_target_z` (the plan's clearance above the bed)."""
    look_s: float
    ramp_end_s: float
    p_WS_model: np.ndarray
    target_z: float
    min_target_z: float
    # Added to the seen − modelled shift: the plan aims 1.2 mm above its model of the site, which its
    # open jaws then press down (plan aim on sim_wide seed 0: the site ended 0.5 mm proximal of the jaws'
    # centre); aimed at the seen site the jaws do not press it, so the aim drops the 1.2 mm and goes this
    # far past the site along the shaft instead (with the 1.2 mm kept, the site sat 1.2 mm distal of the
    # centre and squeezed out of the jaw tips: seed 0's cut lost).
    aim_correction_W: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))

    def offset(self, p_WS_seen: np.ndarray) -> np.ndarray:
        """The shift of the dissector's plan for the site seen at `p_WS_seen`."""
        d = np.asarray(p_WS_seen, float) - self.p_WS_model + self.aim_correction_W
        d[2] = max(d[2], self.min_target_z - self.target_z)
        return d

    def ramp(self, t: float) -> float:
        """0 before the look, 1 from ramp_end_s on, minimum-jerk between."""
        tau = min(max((t - self.look_s) / max(self.ramp_end_s - self.look_s, 1e-9), 0.0), 1.0)
        return tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)


@dataclasses.dataclass
class SurgeonPlan:
    waypoints: dict                  # arm -> list[Waypoint], increasing time
    energy_intervals: list           # [(t_on, t_off)] of the energy request
    phase_boundaries_s: np.ndarray   # len(PHASES) + 1
    trocars: dict
    tremor: dict                     # arm -> (amplitudes (3, k), frequencies (k,), phases (3, k))
    reaim: CutReaim | None = None    # the dissector's re-aim at the seen cut site (cut_aim "look")

    def sample(self, arm: str, t: float):
        """(p_WE, roll, jaw) of an arm at time t: minimum-jerk between waypoints, plus tremor."""
        wps = self.waypoints[arm]
        if t <= wps[0].time_s:
            a = b = wps[0]
            s = 0.0
        elif t >= wps[-1].time_s:
            a = b = wps[-1]
            s = 0.0
        else:
            k = next(i for i in range(1, len(wps)) if wps[i].time_s >= t)
            a, b = wps[k - 1], wps[k]
            tau = (t - a.time_s) / max(b.time_s - a.time_s, 1e-9)
            s = tau ** 3 * (10 - 15 * tau + 6 * tau ** 2)
        p = a.p_WE + s * (b.p_WE - a.p_WE)
        roll = a.roll + s * wrap_angle(b.roll - a.roll)
        jaw = a.jaw + s * (b.jaw - a.jaw)
        amp, freq, phase = self.tremor[arm]
        p = p + (amp * np.sin(2 * np.pi * freq * t + phase)).sum(axis=1)
        return p, float(roll), float(jaw)

    def energy_request(self, t: float) -> float:
        return float(any(on <= t < off for on, off in self.energy_intervals))


@dataclasses.dataclass
class SurgeonConfig:
    max_speed_m_s: float = 0.11
    speed_variability: float = 0.15
    tremor_amplitude_m: float = 0.0002
    grasp_fraction: float = 0.78   # along the appendix from its base
    cut_fraction: float = 0.24
    # Where along the appendix the surgeon cuts varies by ± this fraction (0.01 of 50 mm: ± 0.5 mm;
    # the dissector's jaws bite only ~4 mm of the appendix's length, see `cut_lead_m`).
    cut_fraction_spread: float = 0.01
    lift_m: float = 0.02
    # The lift also draws the appendix this far along its axis toward its free end (counter-traction).
    lift_traction_m: float = 0.004
    # The dissector closes this far beyond the (lifted) cut site toward the grasper: squeezed between
    # the jaws, the tensioned appendix creeps toward the grasper's traction by 1–2 mm while they close
    # (issue 12: with the jaw centred 2.3 mm behind the site the tissue left the ~4 mm bite, seeds 0, 6).
    cut_lead_m: float = 0.0015
    # An atraumatic grasp closes the grasper only part way: fully closed parallel jaws squeeze soft
    # tissue out sideways.
    grasp_jaw_aperture: float = 0.3
    # The dissector closes to a thin gap: tissue squeezed between the jaws for the energised cut.
    cut_jaw_aperture: float = 0.06
    # After the energised cut the dissector opens and backs out this far along its shaft (0: it stays
    # clamped on the divided tissue to the end of the episode). No random draw: the plan before is the same.
    # A clamp held on tissue is the plant's most expensive contact (issue 10: released, a 15 s episode
    # ran 1.14x faster; the 16-seed protocol's stages were unchanged).
    release_retract_m: float = 0.008
    # Where the dissector aims the cut: "plan" at the plan's model of the lifted cut site (the cantilever
    # raise and traction above, fitted on sim.yaml's scene); "look" re-aims its last approach at the cut
    # site it sees (the simulated deformed appendix) when it pauses 15 mm back on the shaft line. On
    # sim_wide.yaml's scene the lifted site lies 2.5–3.8 mm above the model (docs/scene_randomisation.md).
    cut_aim: str = "plan"
    # cut_aim "look": the dissector's jaws centre this far past the seen site along the shaft (distal).
    look_depth_past_m: float = 0.0005


def _min_jerk_duration(distance: float, peak_speed: float, minimum: float = 0.35) -> float:
    # A minimum-jerk segment's peak speed is 1.875 × its mean speed.
    return max(minimum, 1.875 * distance / peak_speed)


def _jaw_roll(p_WT, p_WE, axis_W, roll_now: float) -> float:
    """Roll that turns the jaw-closing axis (tip x) across the appendix axis, nearest the current roll."""
    c = trocar_from_tip_position(p_WT, p_WE, 0.0)
    z = rotation_from_trocar(0.0, c.depression, c.heading).col(2)
    x = np.cross(z, axis_W)
    x /= np.linalg.norm(x)
    best = None
    for sign in (1.0, -1.0):
        R = np.column_stack([sign * x, np.cross(z, sign * x), z])
        from pydrake.math import RotationMatrix
        roll = trocar_from_rotation(RotationMatrix(R))[0]
        if best is None or abs(wrap_angle(roll - roll_now)) < abs(wrap_angle(best - roll_now)):
            best = roll
    return float(roll_now + wrap_angle(best - roll_now))


def plan_appendectomy(appendix, trocars: dict, start: dict, config: SurgeonConfig, duration_s: float,
                      rng: np.random.Generator, jaw_half_lengths: dict | None = None,
                      bed_z: float = 0.0) -> SurgeonPlan:
    """start: arm -> (p_WE, roll) of the tip at t = 0; jaw_half_lengths: arm -> half jaw length (m)."""
    jaw_half_lengths = jaw_half_lengths or {arm: 0.0 for arm in trocars}

    def speed():
        return config.max_speed_m_s * rng.uniform(1.0 - 2 * config.speed_variability, 1.0)

    def pause(lo=0.15, hi=0.45):
        return rng.uniform(lo, hi)

    axis = appendix.axis_W
    # Grasp the top half of the appendix near its free end; cut near the base.
    grasp = appendix.point_on_axis(config.grasp_fraction + rng.uniform(-0.03, 0.03)) + UP * 0.0008
    lift = grasp + UP * config.lift_m + axis * config.lift_traction_m
    # The lifted appendix raises the cut site a little (cantilever shape ~ x²(3L − x)) and stretches:
    # a point at fraction r of the way from the base to the grasp moves r × the traction along the axis.
    r = config.cut_fraction / config.grasp_fraction
    spread = config.cut_fraction_spread
    cut = appendix.point_on_axis(config.cut_fraction + rng.uniform(-spread, spread)) \
        + UP * (CUT_AIM_ABOVE_SITE_M + config.lift_m * r * r * (3 - r) / 2) \
        + axis * (r * config.lift_traction_m + config.cut_lead_m)

    approach_times = {}

    def approach(arm, target, t0, roll0):
        """Waypoints: turn and move to a point 15 mm back along the shaft line, then go in along it."""
        p_WT = trocars[arm]
        # Keep the jaw ends clear of the tissue bed below the appendix.
        s = (target - p_WT) / np.linalg.norm(target - p_WT)
        clearance = jaw_half_lengths[arm] * abs(s[2]) + 0.0015 + bed_z
        target = np.array([target[0], target[1], max(target[2], clearance)])
        s = (target - p_WT) / np.linalg.norm(target - p_WT)
        pre = target - 0.015 * s
        roll = _jaw_roll(p_WT, target, axis, roll0)
        p0 = wps[arm][-1].p_WE
        t1 = t0 + _min_jerk_duration(np.linalg.norm(pre - p0), speed())
        t2 = t1 + pause(0.1, 0.3)
        t3 = t2 + _min_jerk_duration(0.015, 0.4 * speed())
        wps[arm] += [Waypoint(t1, pre, roll, 1.0), Waypoint(t2, pre, roll, 1.0), Waypoint(t3, target, roll, 1.0)]
        approach_times[arm] = (t2, t3, target, clearance)
        return t3, roll

    wps = {arm: [Waypoint(0.0, np.asarray(p, float), float(roll), 1.0)] for arm, (p, roll) in start.items()}
    # Grasp approach (left).
    t, roll_l = approach("left", grasp, pause(0.2, 0.5), start["left"][1])
    t_close = t + pause(0.1, 0.25)
    t = t_close + rng.uniform(0.5, 0.7)
    hold = config.grasp_jaw_aperture
    wps["left"] += [Waypoint(t_close, grasp, roll_l, 1.0), Waypoint(t, grasp, roll_l, hold)]
    t_lift = t + pause(0.2, 0.4)
    # Lift (left), slower: the surgeon feels the tissue.
    t = t_lift + _min_jerk_duration(np.linalg.norm(lift - grasp), 0.2 * speed(), minimum=1.2)
    wps["left"] += [Waypoint(t_lift, grasp, roll_l, hold), Waypoint(t, lift, roll_l, hold)]
    t_cut_approach = t + pause(0.1, 0.3)
    # Cut approach (right): jaws across the appendix at the cut site, then close on it.
    wps["right"].append(Waypoint(t_cut_approach, wps["right"][0].p_WE, wps["right"][0].roll, 1.0))
    t, roll_r = approach("right", cut, t_cut_approach, start["right"][1])
    t_close = t + pause(0.1, 0.25)
    t = t_close + rng.uniform(0.5, 0.7)
    wps["right"] += [Waypoint(t_close, cut, roll_r, 1.0), Waypoint(t, cut, roll_r, config.cut_jaw_aperture)]
    t_cut = t + pause(0.15, 0.3)
    energy = [(t_cut, t_cut + rng.uniform(1.4, 1.8))]
    end = max(duration_s, energy[0][1] + 0.5)
    if config.release_retract_m > 0:
        # Open 0.1 s after the pedal, then back out along the shaft line (toward the trocar).
        t_off, p_cut = energy[0][1], wps["right"][-1].p_WE
        s_back = trocars["right"] - p_cut
        p_back = p_cut + config.release_retract_m * s_back / np.linalg.norm(s_back)
        wps["right"] += [Waypoint(t_off + 0.1, p_cut, roll_r, config.cut_jaw_aperture),
                         Waypoint(t_off + 0.5, p_cut, roll_r, 1.0), Waypoint(t_off + 1.0, p_back, roll_r, 1.0)]
        end = max(end, t_off + 1.0)
    for arm in wps:
        last = wps[arm][-1]
        wps[arm].append(Waypoint(end, last.p_WE, last.roll, last.jaw))
    boundaries = np.array([0.0, t_lift, t_cut_approach, t_cut, end])

    tremor = {}
    for arm in wps:
        k = 3
        tremor[arm] = (rng.uniform(0.3, 1.0, (3, k)) * config.tremor_amplitude_m / k,
                       rng.uniform(8.0, 12.0, k), rng.uniform(0, 2 * np.pi, (3, k)))
    reaim = None
    if config.cut_aim == "look":  # no random draw: the plan is the same, only the look is added
        t2, t3, target, clearance = approach_times["right"]
        s = (target - trocars["right"]) / np.linalg.norm(target - trocars["right"])  # distal along the shaft
        reaim = CutReaim(look_s=t2, ramp_end_s=t3, p_WS_model=lifted_cut_site(appendix, config),
                         target_z=float(target[2]), min_target_z=float(clearance),
                         aim_correction_W=-UP * CUT_AIM_ABOVE_SITE_M + s * config.look_depth_past_m)
    return SurgeonPlan(waypoints=wps, energy_intervals=energy, phase_boundaries_s=boundaries,
                       trocars=trocars, tremor=tremor, reaim=reaim)


def lifted_cut_site(appendix, config: SurgeonConfig) -> np.ndarray:
    """The plan's model of where the lift puts the material cut site (the point on the axis at
    `cut_fraction`, the StageMonitor's): a cantilever raise and the traction along the axis."""
    r = config.cut_fraction / config.grasp_fraction
    return appendix.point_on_axis(config.cut_fraction) + UP * (config.lift_m * r * r * (3 - r) / 2) \
        + appendix.axis_W * (r * config.lift_traction_m)
