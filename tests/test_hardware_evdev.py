"""A foot switch through evdev (issue 24, item 4): `operator_input: evdev` reads the kernel's
`struct input_event`s from the switch's device file; the dead-man and the pedal are held from key-down
to key-up and released at the key-up at once (not after a key-repeat timeout).

This machine's kernel has no uinput (no /dev/uinput, none in /proc/misc), so the tests write recorded
event streams in the kernel's format into a pipe, a FIFO and a file, which EvdevKeys reads exactly as
it reads /dev/input/eventN."""

import os
import time

import pytest

from lapdrake.hardware.evdev_input import (EV_KEY, EV_SYN, INPUT_EVENT, KEY_DOWN, KEY_REPEAT, KEY_UP, SYN_DROPPED,
                                           EvdevKeys, input_event, key_events)
from lapdrake.hardware.operator_input import TerminalKeys
from lapdrake.resources import diagram_file
from lapdrake.scenario import ScenarioError, load_scenario, validate_scenario

DEAD_MAN, PEDAL, ARM = 0x100, 0x101, 30  # BTN_0, BTN_1, KEY_A


def _wait(predicate, timeout_s=2.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return time.monotonic()
        time.sleep(0.001)
    return None


def test_struct_input_event_is_the_kernel_s_24_bytes_on_this_abi():
    assert INPUT_EVENT.size == 24
    sec, usec, type_, code, value = INPUT_EVENT.unpack(input_event(EV_KEY, DEAD_MAN, KEY_DOWN, 12.5))
    assert (sec, usec, type_, code, value) == (12, 500000, EV_KEY, DEAD_MAN, KEY_DOWN)


def test_key_up_releases_the_dead_man_at_once_through_a_pipe():
    r, w = os.pipe()
    keys = EvdevKeys(r, time.monotonic, DEAD_MAN, PEDAL, arm_code=ARM).start()
    try:
        now = time.monotonic
        assert not keys.state(now()).operator_enable
        os.write(w, key_events(ARM, KEY_DOWN) + key_events(ARM, KEY_UP) + key_events(DEAD_MAN, KEY_DOWN))
        assert _wait(lambda: keys.state(now()).operator_enable and keys.state(now()).armed)
        # Held with no repeats for longer than a terminal's hold timeout: still held (a switch's state).
        time.sleep(1.5 * keys.hold_timeout_s)
        assert keys.state(now()).operator_enable
        os.write(w, input_event(EV_KEY, DEAD_MAN, KEY_REPEAT) + key_events(PEDAL, KEY_DOWN))
        assert _wait(lambda: keys.state(now()).pedal)
        t_up = now()
        os.write(w, key_events(DEAD_MAN, KEY_UP))
        released = _wait(lambda: not keys.state(now()).operator_enable)
        # Released as soon as the reader saw the event: far inside the keyboard's 0.6 s repeat timeout
        # (a 50 ms bound: a thread wake-up on a loaded two-core machine, the console's own 10 ms tick aside).
        assert released is not None and released - t_up < 0.05, released and released - t_up
        assert keys.state(now()).pedal  # the other switch is still down
        os.write(w, key_events(PEDAL, KEY_UP))
        assert _wait(lambda: not keys.state(now()).pedal)
        assert [k for _, k in keys.presses] == ["a", " ", "f"]  # one press per key-down, none per repeat
    finally:
        os.close(w)
    assert _wait(lambda: keys.device_lost != "")  # the writer went away: the device is gone


def test_a_lost_report_or_an_unplugged_switch_releases_everything():
    r, w = os.pipe()
    keys = EvdevKeys(r, time.monotonic, DEAD_MAN, PEDAL).start()
    now = time.monotonic
    os.write(w, key_events(DEAD_MAN, KEY_DOWN) + key_events(PEDAL, KEY_DOWN))
    assert _wait(lambda: keys.state(now()).operator_enable and keys.state(now()).pedal)
    os.write(w, input_event(EV_SYN, SYN_DROPPED, 0))  # the kernel's buffer overflowed: state unknown
    assert _wait(lambda: not keys.state(now()).operator_enable and not keys.state(now()).pedal)
    assert keys.dropped_reports == 1
    os.write(w, key_events(DEAD_MAN, KEY_DOWN))
    assert _wait(lambda: keys.state(now()).operator_enable)
    os.close(w)  # unplugged
    assert _wait(lambda: not keys.state(now()).operator_enable and keys.device_lost)


def test_a_recorded_stream_in_a_file_plays_through_and_ends_released(tmp_path):
    recording = tmp_path / "footswitch.events"
    recording.write_bytes(key_events(DEAD_MAN, KEY_DOWN, 1.0) + input_event(EV_KEY, DEAD_MAN, KEY_REPEAT, 1.3)
                          + key_events(DEAD_MAN, KEY_UP, 2.0) + key_events(DEAD_MAN, KEY_DOWN, 3.0)
                          + b"\x00" * 7)  # a torn last event is not an event
    keys = EvdevKeys(str(recording), time.monotonic, DEAD_MAN, PEDAL).start()
    assert _wait(lambda: keys.device_lost == "end of stream")
    assert keys.events == 7 and [k for _, k in keys.presses] == [" ", " "]
    assert not keys.state(time.monotonic()).operator_enable  # the stream ended: released


def test_a_keyboard_beside_the_switch_gives_the_toggles_but_never_the_dead_man():
    r, w = os.pipe()
    kr, kw = os.pipe()
    keyboard = TerminalKeys(time.monotonic, stream=os.fdopen(kr, "r"))
    keyboard.start = lambda: (keyboard._thread.start(), keyboard)[1]  # a pipe is no terminal: no cbreak mode
    keys = EvdevKeys(r, time.monotonic, DEAD_MAN, PEDAL, keyboard=keyboard).start()
    now = time.monotonic
    os.write(kw, b"a  f")  # arm, then the keyboard's space and f: not the dead-man, not the pedal
    assert _wait(lambda: keys.state(now()).armed)
    time.sleep(0.05)
    assert not keys.state(now()).operator_enable and not keys.state(now()).pedal
    os.write(w, key_events(DEAD_MAN, KEY_DOWN))
    assert _wait(lambda: keys.state(now()).operator_enable)
    os.close(w), os.close(kw)


def test_the_station_reads_its_switch_from_the_scenario_s_device(tmp_path):
    from lapdrake.stations.hardware_station import make_hardware_io
    from lapdrake.stations.rig import resolve_rig
    fifo = tmp_path / "event-kbd"
    os.mkfifo(fifo)
    scenario = load_scenario(diagram_file("hardware.yaml"))
    scenario.station.operator_input = "evdev"
    scenario.station.evdev.device = str(fifo)
    scenario.station.evdev.dead_man_code = 183  # KEY_F13, a switch presented as a keyboard
    validate_scenario(scenario)
    io = make_hardware_io(scenario.station, resolve_rig(scenario.rig))
    assert isinstance(io.operator, EvdevKeys)
    w = os.open(fifo, os.O_RDWR)  # (a FIFO opens once both ends are there)
    io.operator.start()
    os.write(w, key_events(183, KEY_DOWN))
    assert _wait(lambda: io.operator.state(0.0).operator_enable)
    os.write(w, key_events(183, KEY_UP))
    assert _wait(lambda: not io.operator.state(0.0).operator_enable)
    os.close(w)


def test_the_console_port_follows_the_switch(tmp_path):
    """Through the OperatorConsole system, the station's `operator_enable` port: released within one
    console period of the key-up being read."""
    from pydrake.systems.analysis import Simulator
    from lapdrake.systems.hardware.operator_console import OperatorConsole
    r, w = os.pipe()
    keys = EvdevKeys(r, time.monotonic, DEAD_MAN, PEDAL).start()
    console = OperatorConsole(keys, period_s=0.01)
    simulator = Simulator(console)
    context = simulator.get_mutable_context()
    port = console.GetOutputPort("operator_enable")
    simulator.AdvanceTo(0.02)
    assert port.Eval(context)[0] == 0
    os.write(w, key_events(DEAD_MAN, KEY_DOWN))
    _wait(lambda: keys.state(0.0).operator_enable)
    simulator.AdvanceTo(0.04)
    assert port.Eval(context)[0] == 1
    os.write(w, key_events(DEAD_MAN, KEY_UP))
    _wait(lambda: not keys.state(0.0).operator_enable)
    simulator.AdvanceTo(0.04 + 0.01 + 1e-6)  # the next console tick
    assert port.Eval(context)[0] == 0
    os.close(w)


@pytest.mark.parametrize("change, key", [({"device": ""}, "station.evdev.device"),
                                         ({"dead_man_code": -1}, "station.evdev.dead_man_code"),
                                         ({"pedal_code": 256}, "station.evdev"),
                                         ({"estop_code": 4000}, "station.evdev.estop_code")])
def test_a_bad_evdev_section_is_refused_naming_its_key(change, key):
    scenario = load_scenario(diagram_file("hardware.yaml"))
    scenario.station.operator_input = "evdev"
    scenario.station.evdev.device = "/dev/input/event7"
    for k, v in change.items():
        setattr(scenario.station.evdev, k, v)
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
        validate_scenario(scenario)
