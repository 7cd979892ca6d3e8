"""The station port contract (docs/design.md §1) and the names every part of lapdrake shares.

The ControlStack never knows whether it runs on SimStation, ReplayStation or HardwareStation: it only
sees the ports named here. Keep these names identical across stations.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

ARMS = ("left", "right")  # left = grasper, right = cutting instrument / dissector.

# Station outputs.
ENDOSCOPE_IMAGE = "endoscope_image"  # AbstractValue[TimestampedImage]; black frames when there is no camera
PEDAL = "pedal"  # AbstractValue[TimestampedPedal]
ARMED = "armed"  # BasicVector(1): 1 = the energy source is armed (the console's key switch)
OPERATOR_ENABLE = "operator_enable"  # BasicVector(1): 1 = the operator's dead-man switch is held


def logger_port(arm: str) -> str:
    """AbstractValue[LoggerBuffer] output of a station."""
    return f"{arm}_logger"


def instrument_state_port(arm: str) -> str:
    """BasicVector(5) [roll, depression, heading, depth_m, jaw]: a SimStation's true instrument state
    (SIM_ONLY_OUTPUTS: the control stack never reads it)."""
    return f"{arm}_instrument_state"


def robot_state_port(arm: str) -> str:
    """BasicVector(14): measured q (7) then v (7); NaN in replay of hand-held demonstrations."""
    return f"{arm}_robot_state"


# Station inputs.
def position_command_port(arm: str) -> str:
    """BasicVector(7): commanded FR3 joint positions."""
    return f"{arm}_position_command"


def jaw_command_port(arm: str) -> str:
    """BasicVector(1): jaw aperture, 0 closed ... 1 open."""
    return f"{arm}_jaw_command"


ENERGY_COMMAND = "energy_command"  # BasicVector(1): 1 = energise, already through the interlock.

NUM_JOINTS = 7


class ScenarioError(ValueError):
    """A scenario value is missing, of the wrong type, or physically out of range (names the key).
    Beside the contract: every layer may refuse a scenario, from the stations to the applications."""


class ImmutableValue:
    """A port or state value that is never mutated after it is made (frozen dataclasses whose arrays are
    never written in place): Contexts share it instead of deep-copying it on every clone and state copy."""

    def __deepcopy__(self, memo):
        return self


def station_outputs() -> tuple[str, ...]:
    """Every output port a station must provide, on every configuration: the closed contract."""
    return ((ENDOSCOPE_IMAGE,) + tuple(logger_port(arm) for arm in ARMS)
            + tuple(robot_state_port(arm) for arm in ARMS) + (PEDAL, ARMED, OPERATOR_ENABLE))


def station_inputs() -> tuple[str, ...]:
    """Every input port a station must accept."""
    return (tuple(position_command_port(arm) for arm in ARMS) + tuple(jaw_command_port(arm) for arm in ARMS)
            + (ENERGY_COMMAND,))


# Outputs only a simulator has (ground truth). Only the simulation-only systems (evaluation, the
# scripted surgeon, drawing) read them; no system of the control stack is wired to them.
SIM_ONLY_OUTPUTS = ("body_poses", "deformable_configuration", "query_object", "left_instrument_state",
                    "right_instrument_state", "energy_state",
                    "episode_seed")  # the last only when the station draws its episodes from the Context

# Surgical phases, in the fixed order they occur (docs/design.md §5). The ordinal is the index.
PHASES = ("grasp_approach", "lift", "cut_approach", "cut")

# Policy observation per arm (docs/design.md §2). Heading is deliberately absent (magnetometer drift).
OBS_FIELDS = ("cos_roll", "sin_roll", "depression", "depth_norm")
OBS_NAMES = tuple(f"{arm}.{field}" for arm in ARMS for field in OBS_FIELDS)

# Action chunk per step: per arm tip-frame deltas relative to the chunk's anchor tip pose, absolute
# jaw aperture; then the absolute energy channel owned by the right arm.
ACTION_ARM_FIELDS = ("dx", "dy", "dz", "droll", "jaw")
ACTION_NAMES = tuple(f"{arm}.{field}" for arm in ARMS for field in ACTION_ARM_FIELDS) + ("right.energy",)
CHUNK_LENGTH = 16
ACTION_RATE_HZ = 10.0
N_OBS = 2
IMAGE_WIDTH = 320
IMAGE_HEIGHT = 192

# Logger channel names and the layout of each channel's value vector.
LOGGER_CHANNELS = {
    # Gravity-referenced attitude quaternion (w, x, y, z) of the board frame in the world, gyro (rad/s,
    # board frame), accel (m/s², board frame).
    "imu": ("qw", "qx", "qy", "qz", "gx", "gy", "gz", "ax", "ay", "az"),
    # ToF range from the board down the shaft to the trocar, metres.
    "tof": ("range_m",),
    # Hall jaw channel: jaw aperture estimate 0..1 and the raw ADC count it came from.
    "hall": ("aperture", "raw_adc"),
}


@dataclasses.dataclass(frozen=True)
class LoggerChannelSamples(ImmutableValue):
    """Samples of one logger channel, oldest first.

    host_time_s: host receive time (the earliest receive point), seconds.
    board_time_s: the board's own clock stamp, seconds (offset and drift against the host).
    values: (N, len(LOGGER_CHANNELS[channel])) array.
    """

    host_time_s: np.ndarray
    board_time_s: np.ndarray
    values: np.ndarray

    @staticmethod
    def empty(channel: str) -> "LoggerChannelSamples":
        width = len(LOGGER_CHANNELS[channel])
        return LoggerChannelSamples(np.zeros(0), np.zeros(0), np.zeros((0, width)))

    def __len__(self) -> int:
        return len(self.host_time_s)

    def appended(self, host_time_s: Sequence[float], board_time_s: Sequence[float],
                 values: np.ndarray, capacity: int) -> "LoggerChannelSamples":
        """Returns a new buffer with the samples appended, keeping only the newest `capacity`."""
        # The buffer's own width: `-1` cannot be inferred from an empty batch.
        values = np.asarray(values, dtype=float).reshape(len(host_time_s), self.values.shape[1])
        host = np.concatenate([self.host_time_s, host_time_s])[-capacity:]
        board = np.concatenate([self.board_time_s, board_time_s])[-capacity:]
        vals = np.concatenate([self.values, values])[-capacity:]
        return LoggerChannelSamples(host, board, vals)


@dataclasses.dataclass(frozen=True)
class LoggerBuffer(ImmutableValue):
    """The `{arm}_logger` port value: a bounded buffer of timestamped samples per channel.

    `generation` is "exvivo" or "invivo"; `channels` maps a LOGGER_CHANNELS key to its samples.
    """

    generation: str = "invivo"
    channels: dict = dataclasses.field(default_factory=lambda: {
        name: LoggerChannelSamples.empty(name) for name in LOGGER_CHANNELS})

    def newest_host_time_s(self) -> float:
        times = [c.host_time_s[-1] for c in self.channels.values() if len(c)]
        return max(times) if times else -np.inf


@dataclasses.dataclass(frozen=True)
class TimestampedImage(ImmutableValue):
    """The `endoscope_image` port value: an RGB uint8 image (H, W, 3) and its capture time (host clock).

    `frame_index` counts frames from the start of the episode (an index into a recorded video).
    """

    capture_time_s: float = -np.inf
    rgb: np.ndarray = dataclasses.field(
        default_factory=lambda: np.zeros((IMAGE_HEIGHT, IMAGE_WIDTH, 3), np.uint8))
    frame_index: int = -1


@dataclasses.dataclass(frozen=True)
class TimestampedPedal(ImmutableValue):
    """The `pedal` port value: energy pedal pressed or not, and the host time of the last change."""

    host_time_s: float = -np.inf
    pressed: bool = False

