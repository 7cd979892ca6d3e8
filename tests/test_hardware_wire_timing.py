"""The wire costs no accuracy (issue 24, item 2): the sim-driver's command latch takes every command once,
in order, so two commands that arrive between two of its samples (a burst) are not one applied and one
skipped — a skipped command stopped the simulated arm for a period and then jumped it, the RCM spikes
traced by benchmarks/trace_wire_rcm.py."""

import numpy as np
import pytest

from drake import lcmt_robot_state


def _latch(in_order: bool):
    from pydrake.lcm import DrakeLcm
    from pydrake.systems.analysis import Simulator
    from lapdrake.hardware.lcm_tap import LcmTap
    from lapdrake.systems.sim.expiring_command_latch import ExpiringCommandLatch
    from lapdrake.systems.hardware.lcm_bus_handler import LcmBusHandler
    from pydrake.systems.framework import DiagramBuilder

    lcm = DrakeLcm("memq://")
    b = DiagramBuilder()
    b.AddSystem(LcmBusHandler(lcm))
    latch = b.AddSystem(ExpiringCommandLatch(LcmTap(lcm, "JAW", lcmt_robot_state, keep=8), 1, [0.0], expire_sec=0.1,
                                             period_s=0.01, extract=lambda m: m.joint_position[:1], in_order=in_order))
    simulator = Simulator(b.Build())
    simulator.Initialize()
    return lcm, latch, simulator


def _send(lcm, t: float, value: float):
    m = lcmt_robot_state()
    m.utime = int(round(t * 1e6))
    m.num_joints = 1
    m.joint_name = ["jaw"]
    m.joint_position = [value]
    lcm.Publish("JAW", m.encode())


def _run(in_order: bool, bursts: set) -> list:
    """One command per 10 ms period, except that the commands of the periods in `bursts` arrive together
    with the next period's; returns the latch's command after each sample."""
    lcm, latch, simulator = _latch(in_order)
    context = simulator.get_mutable_context()
    out, held = [], []
    for k in range(1, 20):
        t = 0.01 * k
        held.append((t, float(k)))
        if k not in bursts:
            for tk, v in held:
                _send(lcm, tk, v)
            held = []
        simulator.AdvanceTo(t + 0.005)  # the bus is handled, then the latch samples at the next period
        out.append(float(latch.GetOutputPort("command").Eval(latch.GetMyContextFromRoot(context))[0]))
    simulator.AdvanceTo(0.205)  # one more sample: a command still pending after a burst is applied now
    out.append(float(latch.GetOutputPort("command").Eval(latch.GetMyContextFromRoot(context))[0]))
    report = latch.GetOutputPort("report").Eval(latch.GetMyContextFromRoot(context))
    return out, report


def test_in_order_every_command_is_applied_once_even_in_a_burst():
    out, report = _run(True, bursts={5, 11})
    # Each command appears, in order: after a burst the stream runs one period later (never more than
    # max_backlog), and the last one is applied one sample after the stream ends.
    assert sorted(set(out)) == [float(k) for k in range(1, 20)], out
    assert all(b - a in (0.0, 1.0) for a, b in zip(out, out[1:])), out
    assert report.accepted == 19 and report.skipped == 0 and report.expired == 0, report


def test_the_newest_each_period_skips_one_command_of_a_burst():
    out, report = _run(False, bursts={5, 11})
    assert 5.0 not in out and 11.0 not in out and report.accepted == 17, (out, report)  # what it used to cost


def test_a_backlog_is_caught_up_not_carried():
    lcm, latch, simulator = _latch(True)
    for k in range(1, 7):  # six at once, then nothing: no lag of six periods builds up
        _send(lcm, 0.001 * k, float(k))
    simulator.AdvanceTo(0.015)
    context = simulator.get_context()
    report = latch.GetOutputPort("report").Eval(latch.GetMyContextFromRoot(context))
    assert latch.GetOutputPort("command").Eval(latch.GetMyContextFromRoot(context))[0] == 6.0
    assert report.skipped == 5


def test_in_order_needs_the_messages_own_values():
    from pydrake.lcm import DrakeLcm
    from lapdrake.hardware.lcm_tap import LcmTap
    from lapdrake.systems.sim.expiring_command_latch import ExpiringCommandLatch
    with pytest.raises(ValueError, match="in_order needs"):
        ExpiringCommandLatch(LcmTap(DrakeLcm("memq://"), "X", lcmt_robot_state, keep=4), 1, [0.0], in_order=True)
