"""One control stack on every station: the same systems, ports and wiring, through contract ports only.

The sim and the replay scenario share the rig and the control stack (diagrams/rig_and_control.yaml);
`build_diagram` builds both. Comparing the two built diagrams' control halves, and checking every wire
between a station and a control-stack system, is what keeps "identical everywhere" true.
"""

import pytest

from lapdrake import contract
from lapdrake.builder import EPISODE_SEED_INPUT, ORACLE_PHASE_INPUT, build_diagram
from lapdrake.corpus.synthetic import make_episode
from lapdrake.resources import diagram_file
from lapdrake.scenario import ScenarioError, load_scenario
from lapdrake.stations.config import HardwareStation




@pytest.fixture(scope="module")
def episode():
    return make_episode("invivo", duration_s=3.0, seed=3)[0]


def _scenarios(driver: str, checkpoint=None):
    sim = load_scenario(diagram_file("sim.yaml"))
    replay = load_scenario(diagram_file("replay.yaml"))
    sim.station.camera.enabled = False  # the contract holds without a camera (black frames)
    for s in (sim, replay):
        s.control.driver = driver
        s.control.phase_source = "manual"
        if checkpoint is not None:
            s.control.policy_checkpoint = str(checkpoint)
    return sim, replay


def _names(diagram) -> dict:
    return {s: s.get_name() for s in diagram.GetSystems()}


def control_wiring(built) -> dict:
    """The control half of a built diagram, by name: systems with their port names and sizes, and every
    connection into a control system or out of one, with a station end named `station`."""
    names = _names(built.diagram)
    station = built.systems["station"]
    control = set(built.control_systems)

    def end(system, port):
        return ("station" if system is station else names[system], port.get_name())

    ports = {}
    for system, name in names.items():
        if name in control:
            ports[name] = (tuple((p.get_name(), p.size()) for p in (system.get_input_port(i)
                                                                      for i in range(system.num_input_ports()))),
                           tuple((p.get_name(), p.size()) for p in (system.get_output_port(i)
                                                                      for i in range(system.num_output_ports()))))
    wires = set()
    for (in_system, in_index), (out_system, out_index) in built.diagram.connection_map().items():
        dst = end(in_system, in_system.get_input_port(in_index))
        src = end(out_system, out_system.get_output_port(out_index))
        if dst == ORACLE_PHASE_INPUT:
            continue  # truth by definition (builder.ORACLE_PHASE_INPUT): the simulator's or the labels'
        if dst == EPISODE_SEED_INPUT:
            continue  # the episode's own randomness, not truth (builder.EPISODE_SEED_INPUT)
        if dst[0] in control or src[0] in control:
            wires.add((src, dst))
    return {"systems": ports, "wires": wires}


def non_contract_wires(built) -> list:
    """Wires between the station and a control-stack system that use a port outside the contract."""
    allowed = set(contract.station_outputs()) | set(contract.station_inputs())
    bad = []
    for src, dst in control_wiring(built)["wires"]:
        for side in (src, dst):
            if side[0] == "station" and side[1] not in allowed:
                bad.append((src, dst))
    return bad


@pytest.mark.parametrize("driver", ["none", "policy"])
def test_sim_and_replay_stations_get_the_identical_control_stack(driver, tiny_checkpoint, episode):
    sim, replay = _scenarios(driver, tiny_checkpoint if driver == "policy" else None)
    a = build_diagram(sim, seed=0)
    b = build_diagram(replay, seed=0, episode=episode)
    assert a.control_systems == b.control_systems
    wiring_a, wiring_b = control_wiring(a), control_wiring(b)
    assert wiring_a["systems"] == wiring_b["systems"]
    assert wiring_a["wires"] == wiring_b["wires"]
    assert "latency_compensator" in a.control_systems and "energy_interlock" in a.control_systems
    if driver == "policy":
        assert {"policy", "chunk_executor", "phase_source"} <= set(a.control_systems)


def test_the_control_stack_reads_only_contract_ports(tiny_checkpoint, episode):
    sim = load_scenario(diagram_file("sim.yaml"))  # the scripted surgeon and the camera on
    assert non_contract_wires(build_diagram(sim, seed=0)) == []
    sim, replay = _scenarios("policy", tiny_checkpoint)
    assert non_contract_wires(build_diagram(sim, seed=0)) == []
    assert non_contract_wires(build_diagram(replay, seed=0, episode=episode)) == []


def test_a_control_system_on_a_sim_only_port_is_caught(monkeypatch):
    # Wire the interlock's cutting-jaw gate to the simulator's truth, as it once was: the check fails.
    from pydrake.systems.primitives import MatrixGain
    import numpy as np
    import lapdrake.builder as builder_module

    class TruthJaw(MatrixGain):
        def __init__(self):
            super().__init__(np.array([[0, 0, 0, 0, 1.0]]))

    def add_control_stack(builder, scenario, rig, ports, systems, *args, **kwargs):
        out = original_add(builder, scenario, rig, ports, systems, *args, **kwargs)
        truth = builder.AddNamedSystem("truth_jaw", TruthJaw())
        builder.Connect(ports["right_instrument_state"], truth.get_input_port())
        out["names"].append("truth_jaw")
        return out

    original_add = builder_module.add_control_stack
    monkeypatch.setattr(builder_module, "add_control_stack", add_control_stack)
    sim = load_scenario(diagram_file("sim.yaml"))
    sim.station.camera.enabled = False
    built = builder_module.build_diagram(sim, seed=0)
    bad = non_contract_wires(built)
    assert bad == [(("station", "right_instrument_state"), ("truth_jaw", "u0"))]


def test_every_station_provides_every_contract_port_without_a_camera():
    sim = load_scenario(diagram_file("sim.yaml"))
    sim.station.camera.enabled = False
    station = build_diagram(sim, seed=0).systems["station"]
    outputs = {station.get_output_port(i).get_name() for i in range(station.num_output_ports())}
    assert set(contract.station_outputs()) <= outputs


def test_the_interlock_gate_reads_the_measured_jaw_and_the_station_switches():
    built = build_diagram(load_scenario(diagram_file("sim.yaml")), seed=0)
    wires = control_wiring(built)["wires"]
    assert (("cutting_jaw_measured", "aperture"), ("energy_interlock", "cutting_jaw_aperture")) in wires
    assert (("station", "right_logger"), ("cutting_jaw_measured", "logger")) in wires
    assert (("station", "armed"), ("energy_interlock", "armed")) in wires
    assert (("station", "operator_enable"), ("energy_interlock", "operator_enable")) in wires


def test_a_tagged_hardware_station_loads(tmp_path):
    path = tmp_path / "hw.yaml"
    path.write_text("scenario:\n  station: !HardwareStation\n    capture_device: /dev/video2\n"
                    "    left: {status_channel: PANDA_STATUS_A}\n  control:\n    driver: none\n")
    scenario = load_scenario(path)
    assert isinstance(scenario.station, HardwareStation) and scenario.station.capture_device == "/dev/video2"
    assert scenario.station.left.status_channel == "PANDA_STATUS_A"
    # drake-franka-driver's default names, one driver per arm.
    assert scenario.station.left.command_channel == "PANDA_COMMAND_LEFT"


def test_the_scripted_surgeon_needs_the_simulator(tmp_path):
    path = tmp_path / "r.yaml"
    path.write_text("scenario:\n  station: !ReplayStation {}\n  control:\n    driver: scripted\n")
    with pytest.raises(ScenarioError, match="control.driver"):
        load_scenario(path)


def test_every_station_type_of_the_union_gets_the_identical_control_stack(tiny_checkpoint, episode):
    import dataclasses
    import typing

    from pydrake.lcm import DrakeLcm

    from lapdrake.hardware.operator_input import ScriptedKeys
    from lapdrake.stations.config import ReplayStation, SimStation, StationConfig
    from lapdrake.stations.hardware_station import make_hardware_io
    from lapdrake.stations.rig import resolve_rig
    sim, _ = _scenarios("policy", tiny_checkpoint)
    reference = control_wiring(build_diagram(sim, seed=0))
    for station_type in typing.get_args(StationConfig):
        scenario = dataclasses.replace(sim, station=station_type())
        kwargs = {}
        if station_type is SimStation:
            scenario.station.camera.enabled = False
        elif station_type is ReplayStation:
            kwargs["episode"] = episode
        elif station_type is HardwareStation:
            scenario.station = load_scenario(diagram_file("hardware.yaml")).station   # its loggers' addresses
            scenario.station.operator_input = "scripted"
            scenario.control.phase_source = "manual"   # no simulator truth to read a phase from
            kwargs["hardware_io"] = make_hardware_io(scenario.station, resolve_rig(scenario.rig), duration_s=1.0,
                                                     lcm=DrakeLcm("memq://"), operator=ScriptedKeys())
        built = build_diagram(scenario, seed=0, **kwargs)
        if station_type is HardwareStation:
            # The phase source differs by design (manual keys instead of the oracle); compare the rest.
            keep = lambda w: {c for c in w if "phase" not in str(c)}  # noqa: E731
            assert keep(control_wiring(built)) == keep(reference), station_type.__name__
        else:
            assert control_wiring(built) == reference, station_type.__name__


def test_an_external_driver_is_given_exactly_when_the_scenario_says_so():
    scenario = load_scenario(diagram_file("sim.yaml"))
    scenario.station.camera.enabled = False
    with pytest.raises(ScenarioError, match="external"):
        build_diagram(scenario, driver=lambda builder, ports, control: None)
    scenario.control.driver = "external"
    with pytest.raises(ScenarioError, match="external"):
        build_diagram(scenario)


def test_without_the_appendix_there_is_nothing_for_the_scripted_surgeon():
    scenario = load_scenario(diagram_file("sim.yaml"))
    scenario.station.camera.enabled = False
    scenario.station.appendix.enabled = False
    with pytest.raises(ScenarioError, match="station.appendix.enabled"):
        build_diagram(scenario)
    scenario.control.driver = "none"
    built = build_diagram(scenario)  # a rigid station: the control stack alone, nothing to score
    assert "stage_monitor" not in built.systems and "energy_interlock" in built.systems
