"""Scenario files (`diagrams/*.yaml`) loaded into typed dataclasses, Drake's hardware_sim idiom.

A scenario is `rig:` (what every station shares), `station:` (a tagged union: `!SimStation`,
`!ReplayStation` or `!HardwareStation`, lapdrake.stations.config), `control:` (the control stack),
`duration_s` and `seed`. The rig and the control stack are written once, in
`diagrams/rig_and_control.yaml`; every scenario file starts from them and gives its station and any
overrides, so "the control half is identical on every station" is visible in one file.

`yaml_load_typed` rejects unknown keys and wrong types; `load_scenario` first names the full key of any
such mistake (e.g. `station.appendix.youngs_modulus_pa`), and `validate_scenario` checks physical ranges.
"""

import copy
import dataclasses
import math
import re
import typing
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_load_typed

from lapdrake.arguments import MAX_DURATION_S
from lapdrake.hardware.lcm_url import checked_lcm_url
from lapdrake.resources import diagram_file
from lapdrake.yaml_io import yaml_problem
from lapdrake.stations.config import (AppendixConfig, ArmRig, CameraConfig, HardwareStation,  # noqa: F401
                                      OperatorConfig, RandomizationConfig, ReplayStation, RigConfig,
                                      SimArm, SimStation, StationConfig)
from lapdrake.contract import ScenarioError
from lapdrake.surgeon_plan import SurgeonConfig
from lapdrake.systems.control.chunk_executor import ChunkExecutorParams
from lapdrake.systems.control.energy_interlock import EnergyInterlockParams
from lapdrake.systems.control.rcm_differential_ik import RcmIkParams
from lapdrake.systems.control.safety_governor import SafetyGovernorParams

DEFAULT_SCENARIO = diagram_file("sim.yaml")
SHARED_SCENARIO = diagram_file("rig_and_control.yaml")
# "external": a driver the caller passes to build_diagram (an experiment, e.g. lapdrake.identify's sweep).
DRIVERS = ("scripted", "policy", "none", "external")


@dataclasses.dataclass
class ControlConfig:
    # "scripted" (the simulator's scripted surgeon: SimStation only), "policy", or "none" (the arms hold).
    driver: str = "scripted"
    policy_checkpoint: str = ""
    phase_source: str = "oracle"      # "oracle" | "manual" | "tcn"
    rcm_ik: RcmIkParams = dataclasses.field(default_factory=RcmIkParams)
    governor: SafetyGovernorParams = dataclasses.field(default_factory=SafetyGovernorParams)
    interlock: EnergyInterlockParams = dataclasses.field(default_factory=EnergyInterlockParams)
    surgeon: SurgeonConfig = dataclasses.field(default_factory=SurgeonConfig)
    trocar_violation_m: float = 0.010
    # Policy driver (docs/design.md §5): compensator latency table ("" = diagrams/latency_{generation}.yaml),
    # policy rate, chunk executor.
    latency_table: str = ""
    invert_lag: bool = False          # undo first-order channel lags before shifting (beyond the paper)
    policy_period_s: float = 0.1
    policy_synchronous: bool = True   # deterministic simulation; hardware runs inference off-thread
    # SimStation, synchronous, no simulated inference delay: infer only the chunks the executor adopts
    # (PolicySystem on_demand: the same chunks, a third of the inferences with n_exec 3).
    policy_on_demand: bool = True
    # Chunk continuation (issue 21): each policy step inpaints the actions the executor has already
    # committed to (ChunkExecutor planned_actions) as the new chunk's prefix. Off until measured.
    policy_inpaint: bool = False
    # Synchronous inference on a background thread while the plant steps (PolicySystem
    # background_inference: the same chunks). "auto": where the process has a second core to give it
    # (Drake's Parallelism.Max() > 1: not inside lapdrake's Ray tasks, which keep one thread each).
    policy_background_inference: str = "off"   # "auto" | "on" | "off" (off until measured to help)
    # Torch intra-op threads for inference. The simulation already keeps one core busy; on two cores
    # a second torch thread oversubscribes and a policy step gets ~10× slower.
    policy_num_threads: int = 1
    phase_checkpoint: str = ""        # the TCN phase predictor, for phase_source: tcn
    # The oracle phase's timing channels (SimStation): seconds of each phase from its start (the
    # StageMonitor's events: grasp, lift, cutting jaw on tissue). Empty: the policy checkpoint's (its
    # training corpus's median, the clock it was shown), else phases.NOMINAL_PHASE_DURATIONS_S.
    oracle_phase_durations_s: typing.List[float] = dataclasses.field(default_factory=list)
    # A blind baseline row of the protocol (lapdrake.evaluation.baselines), with driver "policy": ""
    # (none), "blind_image" (the policy's frames held at the episode's first) or "open_loop_replay" (the
    # mean demonstration `replay_trajectory`, a .npz of baselines.write_mean_demonstration, in the
    # policy's place on its oracle phase clock).
    baseline: str = ""
    replay_trajectory: str = ""
    executor: ChunkExecutorParams = dataclasses.field(default_factory=ChunkExecutorParams)


@dataclasses.dataclass
class Scenario:
    rig: RigConfig = dataclasses.field(default_factory=RigConfig)
    station: StationConfig = dataclasses.field(default_factory=SimStation)
    control: ControlConfig = dataclasses.field(default_factory=ControlConfig)
    duration_s: float = 15.0
    seed: int = 0

    def with_overrides(self, overrides: typing.Mapping[str, typing.Any]) -> "Scenario":
        """A validated copy with each dotted key of `overrides` set (`{"control.driver": "policy"}`).

        The one way to edit a loaded scenario: this scenario is never changed, every key must already
        exist in the schema (a typo is a ScenarioError naming it, as in a file), and the copy is checked
        by `validate_scenario` before it is returned. A value may be a whole section
        (`{"station": ReplayStation(...)}`).
        """
        s = copy.deepcopy(self)
        for key, value in overrides.items():
            *parents, leaf = key.split(".")
            obj = s
            for part in parents:
                obj = getattr(obj, part, _MISSING)
                if obj is _MISSING or not dataclasses.is_dataclass(obj):
                    raise ScenarioError(f"scenario key `{key}` does not exist")
            if not dataclasses.is_dataclass(obj) or leaf not in {f.name for f in dataclasses.fields(obj)}:
                raise ScenarioError(f"scenario key `{key}` does not exist for a !{type(obj).__name__}"
                                    if parents else f"scenario key `{key}` does not exist")
            setattr(obj, leaf, value)
        return validate_scenario(s)


# key path -> (min, max) for physical values; a `station.` key applies to the station types that have it.
_RANGES = {
    "station.time_step_s": (1e-4, 5e-3),
    "station.fem_threads": (0, 64),  # 0: auto (Drake's Parallelism.Max(), DRAKE_NUM_THREADS caps it)
    "station.command_period_s": (1e-4, 0.05),
    "station.logger_update_period_s": (1e-3, 0.05),
    "station.appendix.youngs_modulus_pa": (1e3, 1e6),
    "station.appendix.poissons_ratio": (0.0, 0.499),
    "station.appendix.mass_density_kg_m3": (500.0, 2000.0),
    "station.appendix.radius_m": (0.001, 0.02),
    "station.appendix.length_m": (0.01, 0.15),
    "station.appendix.rings": (1, 4),
    "station.appendix.sectors": (4, 24),
    "station.appendix.layers": (2, 40),
    "station.camera.rate_hz": (1.0, 120.0),
    "station.camera.capture_latency_ms": (0.0, 500.0),
    "station.latency_faithful.arm_delay_ms": (0.0, 1000.0),
    "station.latency_faithful.arm_lag_ms": (0.0, 2000.0),
    "station.logger_buffer_s": (0.1, 60.0),
    # Hardware: the bounds past which a silent stream holds and disarms, and the drivers' expiry.
    "station.expire_sec": (0.01, 1.0),
    "station.status_period_s": (1e-3, 0.02),
    "station.status_stale_after_s": (0.005, 1.0),
    "station.logger_stale_after_s": (0.02, 1.0),
    "station.camera_stale_after_s": (0.05, 2.0),
    "station.recover_after_s": (0.0, 10.0),
    "station.resume_rate_rad_s": (0.01, 1.0),
    "station.clock_lost_after_s": (0.1, 60.0),
    "station.rig_lost_after_s": (0.1, 10.0),
    "control.rcm_ik.period_s": (1e-4, 0.01),
    "control.rcm_ik.max_tip_speed_m_s": (0.001, 0.5),
    "control.rcm_ik.max_tip_accel_m_s2": (0.0, 50.0),      # 0: no bound
    "control.rcm_ik.max_roll_accel_rad_s2": (0.0, 1000.0),
    "control.rcm_ik.max_joint_accel_rad_s2": (0.0, 1000.0),  # 0: no bound; the FR3's is 10
    "control.rcm_ik.instrument_clearance_m": (0.0, 0.05),  # 0: no clearance row
    "control.rcm_ik.clearance_gain_per_s": (0.1, 100.0),
    "control.trocar_violation_m": (1e-4, 0.1),
    "control.surgeon.max_speed_m_s": (0.005, 0.3),
    "control.surgeon.release_retract_m": (0.0, 0.03),      # 0: the dissector stays clamped after the cut
    "control.surgeon.look_depth_past_m": (-0.002, 0.003),  # within the dissector's jaw half-length
    "control.policy_period_s": (0.02, 1.0),
    "duration_s": (0.0, MAX_DURATION_S),
    # Safety parameters: ranges that keep every gate meaningful (docs/design.md §6; docs/safety.md,
    # which gives each range and why; the systems refuse values that defeat a gate however they come).
    # The interlock decides at
    # the policy's action rate or faster; a request counts only above a positive threshold (≤ 0 would
    # grant with no request); the cutting jaw counts as closed only within the first 30 % of its travel
    # (the paper's cautery samples were at most 0.7 % open; 1.0 would grant with the jaw fully open).
    "control.interlock.period_s": (0.01, 0.5),
    "control.interlock.activation_threshold": (0.05, 1.0),
    "control.interlock.jaw_closed_max": (0.0, 0.3),
    # The governor runs at ≥ 20 Hz; the hardware abort is 5 mm, never above the protocol's 10 mm
    # violation; a hand-over needs a Jacobian at least 1e-3 from singular (0 would accept any); a stream
    # may be stale at most 1 s before the arm holds.
    "control.governor.period_s": (1e-3, 0.05),
    "control.governor.abort_rcm_error_m": (1e-4, 0.01),
    "control.governor.joint_limit_margin_rad": (0.0, 0.5),
    "control.governor.min_inverse_condition": (1e-3, 1.0),
    "control.governor.stale_after_s": (0.01, 1.0),
    "control.executor.period_s": (1e-3, 0.1),
    "control.executor.action_period_s": (0.01, 1.0),
    "control.executor.n_exec": (1, 16),
    "control.executor.initial_jaw_aperture": (0.0, 1.0),
    # The executor's energy latch (a request, the interlock still gates it): thresholds in the request
    # range, and a release with the cutting jaw commanded open (never above 0.5 of its travel).
    "control.executor.energy_on": (0.05, 1.0),
    "control.executor.energy_off": (0.05, 1.0),
    "control.executor.energy_jaw_closed_max": (0.0, 0.5),
    "control.executor.arm_delay_s": (0.0, 1.0),
    "control.executor.arm_lag_s": (0.0, 2.0),
    "control.executor.jaw_lead_s": (0.0, 1.0),
}
_CHOICES = {
    "station.contact_approximation": ("sap", "lagged", "similar"),
    "station.camera.render": ("auto", "always"),
    "rig.logger_generation": ("exvivo", "invivo"),
    "rig.left.instrument": ("grasper", "dissector"),
    "rig.right.instrument": ("grasper", "dissector"),
    "control.driver": DRIVERS,
    "control.phase_source": ("oracle", "manual", "tcn"),
    "control.surgeon.cut_aim": ("plan", "look"),   # "look": SimStation only (it sees the deformed appendix)
    "control.executor.timing": ("adoption", "anchor"),
    "control.policy_background_inference": ("auto", "on", "off"),
    "station.logger_transport": ("bleak", "simulated", "sim_driver"),
    "station.clock": ("wall", "sim_driver"),
    "station.operator_input": ("terminal", "scripted", "evdev"),
}
_MISSING = object()


def _get(obj, path: str):
    for part in path.split("."):
        obj = getattr(obj, part, _MISSING)
        if obj is _MISSING:
            return _MISSING
    return obj


def _check_vector(key: str, value, n: int):
    if len(value) != n or not all(math.isfinite(v) for v in value):
        raise ScenarioError(f"scenario key `{key}` needs {n} finite numbers, got {value!r}")


def validate_scenario(s: Scenario) -> Scenario:
    """Checks `s` against the ranges and rules below and returns it unchanged (a ScenarioError names the
    first key that fails). Pure: it reads the scenario and never rewrites it."""
    for key, (lo, hi) in _RANGES.items():
        value = _get(s, key)
        if value is _MISSING:
            continue
        if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
            raise ScenarioError(f"scenario key `{key}` = {value!r} is out of range [{lo}, {hi}]")
    for key, choices in _CHOICES.items():
        value = _get(s, key)
        if value is not _MISSING and value not in choices:
            raise ScenarioError(f"scenario key `{key}` = {value!r} must be one of {choices}")
    durations = _get(s, "control.oracle_phase_durations_s")
    if durations is not _MISSING and len(durations) != 0 and not (len(durations) == 4 and all(
            isinstance(d, (int, float)) and math.isfinite(d) and 0.1 <= d <= 60.0 for d in durations)):
        raise ScenarioError(f"scenario key `control.oracle_phase_durations_s` = {durations!r}: need 4 phase "
                            "durations in [0.1, 60] s (grasp approach, lift, cut approach, cut), or [] for "
                            "the policy checkpoint's")
    step, period = _get(s, "station.time_step_s"), _get(s, "station.command_period_s")
    if step is not _MISSING and period is not _MISSING and abs(period / step - round(period / step)) > 1e-6:
        # The driver-style command ramp advances once per plant step (CommandInterpolator).
        raise ScenarioError(f"scenario key `station.command_period_s` = {period!r} must be a whole number of "
                            f"plant steps (station.time_step_s = {step!r})")
    for arm in ("left", "right"):
        kp = _get(s, f"station.{arm}.jaw_kp")
        if kp not in (_MISSING, None) and not (isinstance(kp, (int, float)) and 1e2 <= kp <= 1e6):
            raise ScenarioError(f"scenario key `station.{arm}.jaw_kp` = {kp!r} is out of range [100, 1e6]")
    for arm in ("left", "right"):
        cfg = getattr(s.rig, arm)
        _check_vector(f"rig.{arm}.base_xyz", cfg.base_xyz, 3)
        _check_vector(f"rig.{arm}.trocar_xyz", cfg.trocar_xyz, 3)
        if cfg.shaft_length_m is not None and not 0.1 <= cfg.shaft_length_m <= 0.6:
            raise ScenarioError(f"scenario key `rig.{arm}.shaft_length_m` = {cfg.shaft_length_m!r} is out of "
                                "range [0.1, 0.6]")
        if isinstance(s.station, SimStation):
            _check_vector(f"station.{arm}.q_nominal", getattr(s.station, arm).q_nominal, 7)
    if isinstance(s.station, SimStation):
        lo, hi = s.station.randomization.youngs_modulus_range_pa
        if not 1e3 <= lo <= hi <= 1e6:
            raise ScenarioError(
                f"scenario key `station.randomization.youngs_modulus_range_pa` = {[lo, hi]!r} is out of range")
        # Half-ranges: non-negative, and short of moving the scene off its bed or out of the arms' reach.
        for key, most in (("appendix_xy_m", 0.03), ("appendix_yaw_rad", 1.0), ("trocar_xy_m", 0.03),
                          ("trocar_z_m", 0.02), ("start_roll_rad", 1.0), ("start_depression_rad", 0.3),
                          ("start_depth_m", 0.03)):
            value = getattr(s.station.randomization, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 <= value <= most):
                raise ScenarioError(f"scenario key `station.randomization.{key}` = {value!r} is out of range [0, {most}]")
    if isinstance(s.station, HardwareStation):
        try:  # the bus stays on this host unless opened deliberately (make_lcm adds ttl=0 where it opens it)
            checked_lcm_url(s.station.lcm_url, s.station.lcm_open)
        except ValueError as e:
            raise ScenarioError(f"scenario key `station.lcm_url`: {e}") from None
        if not s.station.command_period_s <= 0.5 * s.station.expire_sec:
            raise ScenarioError(f"scenario key `station.command_period_s` = {s.station.command_period_s!r} must be at "
                                f"most half of `station.expire_sec` ({s.station.expire_sec!r}), or the drivers "
                                "drop commands between two sends")
        if s.station.operator_input == "evdev":
            ev = s.station.evdev
            if not ev.device:
                raise ScenarioError("scenario key `station.evdev.device`: name the foot switch's input device "
                                    "(e.g. /dev/input/by-id/usb-...-event-kbd) for operator_input: evdev")
            codes = {k: getattr(ev, k) for k in ("dead_man_code", "pedal_code", "arm_code", "next_phase_code",
                                                 "take_over_code", "estop_code")}
            for k, c in codes.items():
                if not (isinstance(c, int) and -1 <= c <= 0x2FF) or (k == "dead_man_code" and c < 0):
                    raise ScenarioError(f"scenario key `station.evdev.{k}` = {c!r} must be a key code 0 … 767"
                                        + ("" if k == "dead_man_code" else " or -1 (none)"))
            used = [c for c in codes.values() if c >= 0]
            if len(used) != len(set(used)):
                raise ScenarioError(f"scenario key `station.evdev`: one key code for two switches ({codes})")
        if not s.station.rig_lost_after_s > s.station.status_stale_after_s:
            raise ScenarioError(f"scenario key `station.rig_lost_after_s` = {s.station.rig_lost_after_s!r} must be "
                                f"longer than `station.status_stale_after_s` ({s.station.status_stale_after_s!r}): "
                                "the arms hold on a stale status before the run ends")
    if s.control.baseline not in ("", "blind_image", "open_loop_replay"):
        raise ScenarioError(f"scenario key `control.baseline` = {s.control.baseline!r} must be '', 'blind_image' "
                            "or 'open_loop_replay'")
    if s.control.baseline and s.control.driver != "policy":
        raise ScenarioError("scenario key `control.baseline` is a policy's baseline row: it needs control.driver 'policy'")
    if s.control.baseline == "open_loop_replay" and not s.control.replay_trajectory:
        raise ScenarioError("scenario key `control.replay_trajectory` is required with control.baseline "
                            "'open_loop_replay' (lapdrake evaluate --replay-pairs DIR writes one)")
    if s.control.driver == "policy" and not s.control.policy_checkpoint:
        raise ScenarioError("scenario key `control.policy_checkpoint` is required when control.driver is 'policy'")
    if s.control.driver == "scripted" and not isinstance(s.station, SimStation) and not (
            isinstance(s.station, HardwareStation) and s.station.clock == "sim_driver"):
        raise ScenarioError(f"scenario key `control.driver` = 'scripted' needs the simulator's truth (a "
                            f"!SimStation, or a !HardwareStation against `lapdrake sim-driver`: "
                            f"station.clock: sim_driver); a !{type(s.station).__name__} runs 'policy' or 'none'")
    if isinstance(s.station, HardwareStation) and s.station.clock == "sim_driver" and s.station.real_hardware:
        raise ScenarioError("scenario key `station.clock` = 'sim_driver' follows the simulated rig's clock: "
                            "never with `station.real_hardware: true` (real robots run on the wall clock)")
    return s


def shared_defaults() -> Scenario:
    """The rig and the control stack every scenario starts from (diagrams/rig_and_control.yaml)."""
    return _load(SHARED_SCENARIO, "shared", Scenario())


def load_scenario(path=None, overrides: typing.Mapping[str, typing.Any] | None = None) -> Scenario:
    """Loads a scenario file (default: diagrams/sim.yaml) over the shared rig and control, with each
    dotted key of `overrides` set as `Scenario.with_overrides` sets it, and validates the result once."""
    path = Path(path) if path else DEFAULT_SCENARIO
    scenario = _load(path, "scenario", shared_defaults())
    return scenario.with_overrides(overrides) if overrides else validate_scenario(scenario)


def _load(path: Path, child_name: str, defaults: Scenario) -> Scenario:
    path = Path(path)
    if not path.exists():
        raise ScenarioError(f"scenario file not found: {path}")
    try:
        raw = yaml.load(path.read_text(), Loader=_TaggedLoader) or {}
    except yaml.YAMLError as e:
        raise ScenarioError(f"{path}: {yaml_problem(e)}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{path}: cannot read the scenario: {getattr(e, 'strerror', None) or e}") from None
    if not isinstance(raw, dict):
        raise ScenarioError(f"{path}: expected a mapping with the top-level key `{child_name}`")
    if child_name not in raw:
        raise ScenarioError(f"{path}: the top-level key `{child_name}` is missing")
    _check_node(raw[child_name], Scenario, "", defaults)
    try:
        return yaml_load_typed(schema=Scenario, filename=str(path), child_name=child_name, defaults=defaults)
    except (RuntimeError, ValueError, TypeError, AssertionError) as e:
        raise ScenarioError(f"{path}: {e}") from None


class _TaggedLoader(yaml.SafeLoader):
    """Reads `!ClassName {...}` as a mapping with its tag under `_tag` (as Drake's loader does), numbers
    as YAML 1.2 does (`2e4` is a float, as for Drake's loader; PyYAML's 1.1 rules read it as a string),
    and refuses a key given twice in one mapping (YAML would silently keep the last)."""

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise ScenarioError(f"scenario key `{key}` is given twice (line {key_node.start_mark.line + 1})")
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


# YAML 1.2 core schema floats (exponent without a dot, e.g. 2e4), ahead of PyYAML's 1.1 resolver.
_TaggedLoader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_TaggedLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(\.[0-9]+|[0-9]+(\.[0-9]*)?)([eE][-+]?[0-9]+)?$|^[-+]?\.(inf|Inf|INF)$|^\.(nan|NaN|NAN)$"),
    list("-+0123456789."))
for _first, _resolvers in _TaggedLoader.yaml_implicit_resolvers.items():
    # Integers must still resolve as int: put the float rule after the int rule of each first character.
    _float = [r for r in _resolvers if r[0] == "tag:yaml.org,2002:float"]
    _resolvers[:] = [r for r in _resolvers if r[0] != "tag:yaml.org,2002:float"] + _float[-1:]


def _tagged_mapping(loader, suffix, node):
    value = loader.construct_mapping(node, deep=True) if isinstance(node, yaml.MappingNode) else {}
    return {**value, "_tag": suffix}


_TaggedLoader.add_multi_constructor("!", _tagged_mapping)


def _union_member(node: dict, schema, default, prefix: str):
    """The Union member a (possibly tagged) mapping selects: its tag, else the default's type."""
    members = typing.get_args(schema)
    tag = node.get("_tag") if isinstance(node, dict) else None
    if tag is None:
        return type(default) if default is not None and type(default) in members else members[0]
    for member in members:
        if member.__name__ == tag:
            return member
    raise ScenarioError(f"scenario key `{prefix}` has the tag !{tag}; expected one of "
                        f"{['!' + m.__name__ for m in members]}")


def _check_node(node, schema, prefix: str, default=None):
    """Names the full key of an unknown field or a wrongly typed value before Drake's loader runs."""
    origin = typing.get_origin(schema)
    if origin is typing.Union:
        members = [m for m in typing.get_args(schema) if m is not type(None)]
        if len(members) < len(typing.get_args(schema)):  # Optional[X]
            if node is None:
                return
            _check_node(node, members[0], prefix, default)
            return
        member = _union_member(node, schema, default, prefix)
        if isinstance(node, dict):
            node = {k: v for k, v in node.items() if k != "_tag"}
        _check_node(node, member, prefix, default if type(default) is member else None)
        return
    if dataclasses.is_dataclass(schema):
        if not isinstance(node, dict):
            raise ScenarioError(f"scenario key `{prefix or 'scenario'}` must be a mapping, got {node!r}")
        if "_tag" in node and node["_tag"] != schema.__name__:
            raise ScenarioError(f"scenario key `{prefix}` has the tag !{node['_tag']}; expected "
                                f"!{schema.__name__}")
        hints = typing.get_type_hints(schema)
        for key, value in node.items():
            if key == "_tag":
                continue
            full = f"{prefix}.{key}" if prefix else key
            if key not in hints:
                kind = f" of a !{schema.__name__}" if prefix == "station" else ""
                raise ScenarioError(f"scenario key `{full}` is unknown{kind} (known: {sorted(hints)})")
            _check_node(value, hints[key], full, getattr(default, key, None))
        return
    if origin is list:
        if not isinstance(node, list):
            raise ScenarioError(f"scenario key `{prefix}` must be a list, got {node!r}")
        for i, item in enumerate(node):
            _check_node(item, typing.get_args(schema)[0], f"{prefix}[{i}]")
        return
    ok = {float: (int, float), int: (int,), bool: (bool,), str: (str,)}.get(schema, (object,))
    if isinstance(node, bool) and schema in (int, float) or not isinstance(node, ok):
        raise ScenarioError(f"scenario key `{prefix}` must be {getattr(schema, '__name__', schema)}, got {node!r}")
