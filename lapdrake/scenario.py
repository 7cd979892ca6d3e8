"""Scenario files (`diagrams/*.yaml`) loaded into typed dataclasses, Drake's hardware_sim idiom.

`yaml_load_typed` rejects unknown keys and wrong types; `validate_scenario` then checks physical ranges
and names the offending key (e.g. `station.appendix.youngs_modulus_pa`).
"""


import dataclasses
import math
from pathlib import Path

import typing

import yaml
from pydrake.common.yaml import yaml_load_typed

from lapdrake.systems.chunk_executor import ChunkExecutorParams
from lapdrake.systems.energy_interlock import EnergyInterlockParams
from lapdrake.systems.rcm_differential_ik import RcmIkParams
from lapdrake.systems.safety_governor import SafetyGovernorParams

from lapdrake.resources import diagram_file
from lapdrake.stations.config import (AppendixConfig, ArmConfig, CameraConfig, RandomizationConfig,  # noqa: F401
                                      SimStationConfig)
from lapdrake.surgeon_plan import SurgeonConfig

DEFAULT_SCENARIO = diagram_file("sim.yaml")


class ScenarioError(ValueError):
    """A scenario value is missing, of the wrong type, or physically out of range."""


@dataclasses.dataclass
class OperatorConfig:
    """The energy interlock's armed state and operator dead-man switch (fixed in simulation)."""

    armed: bool = True
    operator_enable: bool = True


@dataclasses.dataclass
class ControlConfig:
    driver: str = "scripted"          # "scripted" | "policy"
    policy_checkpoint: str = ""
    phase_source: str = "oracle"      # "oracle" | "manual" | "tcn"
    rcm_ik: RcmIkParams = dataclasses.field(default_factory=RcmIkParams)
    governor: SafetyGovernorParams = dataclasses.field(default_factory=SafetyGovernorParams)
    interlock: EnergyInterlockParams = dataclasses.field(default_factory=EnergyInterlockParams)
    operator: OperatorConfig = dataclasses.field(default_factory=OperatorConfig)
    surgeon: SurgeonConfig = dataclasses.field(default_factory=SurgeonConfig)
    trocar_violation_m: float = 0.010
    # Policy driver (DESIGN §5): compensator latency table ("" = diagrams/latency_{generation}.yaml),
    # policy rate, chunk executor.
    latency_table: str = ""
    policy_period_s: float = 0.1
    policy_synchronous: bool = True   # deterministic simulation; hardware runs inference off-thread
    # Torch intra-op threads for inference. The simulation already keeps one core busy; on two cores
    # a second torch thread oversubscribes and a policy step gets ~10× slower.
    policy_num_threads: int = 1
    phase_checkpoint: str = ""        # the TCN phase predictor, for phase_source: tcn
    executor: ChunkExecutorParams = dataclasses.field(default_factory=ChunkExecutorParams)


@dataclasses.dataclass
class Scenario:
    station: SimStationConfig = dataclasses.field(default_factory=SimStationConfig)
    control: ControlConfig = dataclasses.field(default_factory=ControlConfig)
    duration_s: float = 15.0
    seed: int = 0


# key path -> (min, max) for physical values.
_RANGES = {
    "station.time_step_s": (1e-4, 2e-3),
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
    "control.rcm_ik.period_s": (1e-4, 0.01),
    "control.rcm_ik.max_tip_speed_m_s": (0.001, 0.5),
    "control.governor.abort_rcm_error_m": (1e-4, 0.05),
    "control.trocar_violation_m": (1e-4, 0.1),
    "control.surgeon.max_speed_m_s": (0.005, 0.3),
    "control.policy_period_s": (0.02, 1.0),
    "duration_s": (0.0, 3600.0),
}
_CHOICES = {
    "station.contact_approximation": ("sap", "lagged", "similar"),
    "station.logger_generation": ("exvivo", "invivo"),
    "station.left.instrument": ("grasper", "dissector"),
    "station.right.instrument": ("grasper", "dissector"),
    "control.driver": ("scripted", "policy"),
    "control.phase_source": ("oracle", "manual", "tcn"),
}


def _get(obj, path: str):
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def validate_scenario(s: Scenario) -> Scenario:
    for key, (lo, hi) in _RANGES.items():
        value = _get(s, key)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
            raise ScenarioError(f"scenario key `{key}` = {value!r} is out of range [{lo}, {hi}]")
    for key, choices in _CHOICES.items():
        value = _get(s, key)
        if value not in choices:
            raise ScenarioError(f"scenario key `{key}` = {value!r} must be one of {choices}")
    for arm in ("left", "right"):
        cfg = _get(s, f"station.{arm}")
        for field, n in (("base_xyz", 3), ("trocar_xyz", 3), ("q_nominal", 7)):
            value = getattr(cfg, field)
            if len(value) != n or not all(math.isfinite(v) for v in value):
                raise ScenarioError(f"scenario key `station.{arm}.{field}` needs {n} finite numbers, got {value!r}")
    lo, hi = s.station.randomization.youngs_modulus_range_pa
    if not 1e3 <= lo <= hi <= 1e6:
        raise ScenarioError(
            f"scenario key `station.randomization.youngs_modulus_range_pa` = {[lo, hi]!r} is out of range")
    if s.control.driver == "policy" and not s.control.policy_checkpoint:
        raise ScenarioError("scenario key `control.policy_checkpoint` is required when control.driver is 'policy'")
    return s


def load_scenario(path=None) -> Scenario:
    """Loads and validates a scenario file (default: diagrams/sim.yaml)."""
    path = Path(path) if path else DEFAULT_SCENARIO
    if not path.exists():
        raise ScenarioError(f"scenario file not found: {path}")
    _check_keys_and_types(yaml.safe_load(path.read_text()) or {}, path)
    try:
        scenario = yaml_load_typed(schema=Scenario, filename=str(path), child_name="scenario",
                                   defaults=Scenario())
    except (RuntimeError, ValueError, TypeError, AssertionError) as e:
        raise ScenarioError(f"{path}: {e}") from None
    return validate_scenario(scenario)


def _check_keys_and_types(raw: dict, path: Path):
    """Names the full key of an unknown field or a wrongly typed value before Drake's loader runs."""
    if "scenario" not in raw:
        raise ScenarioError(f"{path}: the top-level key `scenario` is missing")
    _check_node(raw["scenario"], Scenario, "")


def _check_node(node, schema, prefix: str):
    if dataclasses.is_dataclass(schema):
        if not isinstance(node, dict):
            raise ScenarioError(f"scenario key `{prefix or 'scenario'}` must be a mapping, got {node!r}")
        hints = typing.get_type_hints(schema)
        for key, value in node.items():
            full = f"{prefix}.{key}" if prefix else key
            if key not in hints:
                raise ScenarioError(f"scenario key `{full}` is unknown (known: {sorted(hints)})")
            _check_node(value, hints[key], full)
        return
    origin = typing.get_origin(schema)
    if origin is list:
        if not isinstance(node, list):
            raise ScenarioError(f"scenario key `{prefix}` must be a list, got {node!r}")
        for i, item in enumerate(node):
            _check_node(item, typing.get_args(schema)[0], f"{prefix}[{i}]")
        return
    ok = {float: (int, float), int: (int,), bool: (bool,), str: (str,)}.get(schema, (object,))
    if isinstance(node, bool) and schema in (int, float) or not isinstance(node, ok):
        raise ScenarioError(f"scenario key `{prefix}` must be {schema.__name__}, got {node!r}")
