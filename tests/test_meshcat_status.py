"""StatusDisplay: phase slider and labels, energy sphere and label, stage flags."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from lapdrake.systems.status_display import StatusDisplay


@pytest.fixture
def meshcat():
    return Meshcat()


def _publish(display, phase, energy, stages=None, tip=None):
    context = display.CreateDefaultContext()
    display.GetInputPort("phase").FixValue(context, [phase, 0.5, 1.0])
    display.GetInputPort("energy_command").FixValue(context, [energy])
    if stages is not None:
        display.GetInputPort("stages").FixValue(context, stages)
    if tip is not None:
        display.GetInputPort("cutting_tip_pose").FixValue(context, AbstractValue.Make(tip))
    display.ForcedPublish(context)


def _labels(meshcat, prefix):
    return [name for name in meshcat.GetButtonNames() if name.startswith(prefix)]


def test_phase_and_energy_are_shown_and_replaced(meshcat):
    display = StatusDisplay(meshcat, stage_names=("grasped", "lifted", "cut"))
    _publish(display, 2.0, 1.0, stages=[1, 1, 0], tip=RigidTransform([0.1, 0.0, 0.2]))
    assert meshcat.GetSliderValue("phase") == 2
    assert _labels(meshcat, "phase: ") == ["phase: cut_approach"]
    assert _labels(meshcat, "energy: ") == ["energy: ON"]
    assert _labels(meshcat, "stages: ") == ["stages: grasped, lifted"]
    assert meshcat.HasPath("status/energy")

    _publish(display, 3.0, 0.0, stages=[1, 1, 1])
    assert meshcat.GetSliderValue("phase") == 3
    assert _labels(meshcat, "phase: ") == ["phase: cut"]
    assert _labels(meshcat, "energy: ") == ["energy: off"]
    assert _labels(meshcat, "stages: ") == ["stages: grasped, lifted, cut"]


def test_other_buttons_are_left_alone(meshcat):
    meshcat.AddButton("Stop Simulation")
    _publish(StatusDisplay(meshcat), 0.0, 0.0)
    assert "Stop Simulation" in meshcat.GetButtonNames()
    assert _labels(meshcat, "phase: ") == ["phase: grasp_approach"]
    assert _labels(meshcat, "stages: ") == []  # no stage names: no stage label


def test_nan_phase_reads_unknown(meshcat):
    _publish(StatusDisplay(meshcat), np.nan, np.nan)
    assert _labels(meshcat, "phase: ") == ["phase: unknown"]
    assert _labels(meshcat, "energy: ") == ["energy: off"]  # NaN is not a grant


def test_publishes_at_10_hz(meshcat):
    display = StatusDisplay(meshcat)
    simulator = Simulator(display)
    context = simulator.get_mutable_context()
    display.GetInputPort("phase").FixValue(context, [1.0, 0.0, 0.0])
    display.GetInputPort("energy_command").FixValue(context, [0.0])
    simulator.AdvanceTo(0.25)
    assert _labels(meshcat, "phase: ") == ["phase: lift"]
    assert simulator.get_num_publishes() == 3  # at 0, 0.1 and 0.2 s
