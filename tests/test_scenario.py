import copy
import re
import textwrap

import numpy as np
import pytest

from lapdrake.resources import diagram_file
from lapdrake.scenario import DEFAULT_SCENARIO, ScenarioError, load_scenario


def _write(tmp_path, text):
    path = tmp_path / "s.yaml"
    path.write_text(textwrap.dedent(text))
    return path


def test_default_scenario_loads_with_its_values():
    s = load_scenario(DEFAULT_SCENARIO)
    assert s.rig.left.instrument == "grasper" and s.rig.right.instrument == "dissector"
    assert 1e-3 <= s.station.time_step_s <= 5e-3
    assert 12e3 <= s.station.appendix.youngs_modulus_pa <= 30e3
    assert s.station.appendix.poissons_ratio == 0.45
    assert s.control.governor.abort_rcm_error_m == 0.005


@pytest.mark.parametrize("name", ["sim.yaml", "sim_wide.yaml", "replay.yaml", "hardware.yaml",
                                  "hardware_sim_driver.yaml"])
def test_every_shipped_scenario_bounds_joint_acceleration_within_the_fr3s(name):
    # The FR3 publishes 10 rad/s² per joint; a command beyond it lurched the simulated wrist 7 mm off its
    # trocar, and a real arm rejects it (docs/scenarios.md).
    assert 0.0 < load_scenario(diagram_file(name)).control.rcm_ik.max_joint_accel_rad_s2 <= 10.0


@pytest.mark.parametrize("text,key", [
    ("scenario:\n  station:\n    bogus: 1\n", "station.bogus"),
    ("scenario:\n  station:\n    time_step_s: fast\n", "station.time_step_s"),
    ("scenario:\n  rig:\n    left: {base_xyz: [1, a, 2]}\n", "rig.left.base_xyz[1]"),
    ("scenario:\n  station: !SimStation\n    left: {q_nominal: [0, 1]}\n", "station.left.q_nominal"),
    ("scenario:\n  station: !ReplayStation\n    time_step_s: 0.001\n", "station.time_step_s"),
    ("scenario:\n  station: !Telescope {}\n", "station"),
    ("scenario:\n  rig:\n    right: {instrument: scalpel}\n", "rig.right.instrument"),
    ("scenario:\n  station:\n    appendix: {youngs_modulus_pa: 5.0e8}\n", "station.appendix.youngs_modulus_pa"),
    ("scenario:\n  station:\n    time_step_s: 0.006\n", "station.time_step_s"),
    ("scenario:\n  station:\n    time_step_s: 0.004\n", "station.command_period_s"),
    ("scenario:\n  station:\n    left: {jaw_kp: -5.0}\n", "station.left.jaw_kp"),
    ("scenario:\n  control:\n    governor: {abort_rcm_error_m: .nan}\n", "control.governor.abort_rcm_error_m"),
    ("scenario:\n  rig:\n    left: {trocar_xyz: [0, 0]}\n", "rig.left.trocar_xyz"),
    ("scenario:\n  control:\n    driver: telepathy\n", "control.driver"),
    # Safety parameters that would defeat a gate (issue: nothing unsafe is configurable).
    ("scenario:\n  control:\n    interlock: {activation_threshold: -1.0}\n", "control.interlock.activation_threshold"),
    ("scenario:\n  control:\n    interlock: {jaw_closed_max: 5.0}\n", "control.interlock.jaw_closed_max"),
    ("scenario:\n  control:\n    interlock: {jaw_closed_max: .nan}\n", "control.interlock.jaw_closed_max"),
    ("scenario:\n  control:\n    interlock: {period_s: -1}\n", "control.interlock.period_s"),
    ("scenario:\n  control:\n    governor: {stale_after_s: 100.0}\n", "control.governor.stale_after_s"),
    ("scenario:\n  control:\n    executor: {n_exec: 0}\n", "control.executor.n_exec"),
])
def test_bad_scenarios_fail_naming_the_key(tmp_path, text, key):
    with pytest.raises(ScenarioError, match=key.replace("[", r"\[").replace("]", r"\]")):
        load_scenario(_write(tmp_path, text))


def test_unreachable_trocar_fails_at_build_time_naming_the_arm(tmp_path):
    from lapdrake.builder import build_diagram
    from lapdrake.systems.control.rcm_kinematics import UnreachableTrocarError
    s = load_scenario(DEFAULT_SCENARIO)
    s.rig.right.trocar_xyz = [3.0, 3.0, 0.5]
    s.station.camera.enabled = False
    with pytest.raises(UnreachableTrocarError, match="right"):
        build_diagram(s)


def test_every_scenario_field_has_a_real_type_so_yaml_can_override_it(tmp_path):
    # pydrake's yaml_load_typed reads dataclass field types as given: a module with
    # `from __future__ import annotations` turns them into strings, and an override of such a field
    # (e.g. control.surgeon.cut_jaw_aperture) then fails with a bare "AssertionError: 0.008".
    import dataclasses
    import typing
    from lapdrake.scenario import Scenario
    stack, seen = [(Scenario, "")], set()
    while stack:
        cls, path = stack.pop()
        if cls in seen:
            continue
        seen.add(cls)
        for f in dataclasses.fields(cls):
            assert not isinstance(f.type, str), f"{path}{f.name}: annotation {f.type!r} is a string"
            stack += [(a, f"{path}{f.name}.") for a in typing.get_args(f.type) or (f.type,)
                      if dataclasses.is_dataclass(a)]
    assert len(seen) > 10
    path = tmp_path / "release.yaml"
    path.write_text(DEFAULT_SCENARIO.read_text().replace(
        "  station: !SimStation\n", "  control:\n    surgeon:\n      release_retract_m: 0.008\n"
        "      cut_jaw_aperture: 0.05\n  station: !SimStation\n", 1))
    surgeon = load_scenario(path).control.surgeon
    assert (surgeon.release_retract_m, surgeon.cut_jaw_aperture) == (0.008, 0.05)


def test_with_overrides_returns_a_validated_copy_and_leaves_the_original():
    from lapdrake.scenario import load_scenario
    base = load_scenario()
    before = copy.deepcopy(base)
    edited = base.with_overrides({"control.driver": "none", "duration_s": 3.0,
                                  "station.randomization.youngs_modulus_range_pa": [2e4, 2e4]})
    assert (edited.control.driver, edited.duration_s) == ("none", 3.0)
    assert edited.station.randomization.youngs_modulus_range_pa == [2e4, 2e4]
    assert base == before  # the caller's scenario is never changed


@pytest.mark.parametrize("overrides, needle", [
    ({"control.drvier": "none"}, "`control.drvier` does not exist"),
    ({"station.nonsense.x": 1}, "`station.nonsense.x` does not exist"),
    ({"control.trocar_violation_m": -1.0}, "`control.trocar_violation_m` = -1.0 is out of range"),
    ({"control.driver": "policy"}, "`control.policy_checkpoint` is required"),
])
def test_with_overrides_refuses_unknown_keys_and_invalid_values(overrides, needle):
    from lapdrake.scenario import load_scenario
    base = load_scenario()
    with pytest.raises(ScenarioError, match=re.escape(needle)):
        base.with_overrides(overrides)
    assert base.control.driver == "scripted"


def test_validation_is_pure():
    from lapdrake.scenario import load_scenario, validate_scenario
    s = load_scenario(diagram_file("hardware.yaml"))
    s.station.lcm_url = "udpm://239.255.76.67:7667"
    before = copy.deepcopy(s)
    assert validate_scenario(s) is s
    assert s == before


def test_load_scenario_with_overrides_is_the_file_edited_once_and_validated():
    from lapdrake.scenario import load_scenario
    overrides = {"control.driver": "none", "duration_s": 3.0}
    assert load_scenario(DEFAULT_SCENARIO, overrides) == load_scenario(DEFAULT_SCENARIO).with_overrides(overrides)
    with pytest.raises(ScenarioError, match=re.escape("`control.drvier` does not exist")):
        load_scenario(DEFAULT_SCENARIO, {"control.drvier": "none"})
    with pytest.raises(ScenarioError, match=re.escape("`control.policy_checkpoint` is required")):
        load_scenario(DEFAULT_SCENARIO, {"control.driver": "policy"})
