"""ReplayStation: plays a recorded Episode on the station port contract, at the recorded times."""

import dataclasses
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from lapdrake.contract import (ARMS, ENDOSCOPE_IMAGE, ENERGY_COMMAND, IMAGE_HEIGHT, IMAGE_WIDTH, NUM_JOINTS,
                               PEDAL, LoggerBuffer, LoggerChannelSamples, TimestampedImage,
                               TimestampedPedal, jaw_command_port, logger_port, position_command_port,
                               robot_state_port)
from lapdrake.corpus.episode import Episode
from lapdrake.corpus.video import open_frames


@dataclasses.dataclass
class ReplayStationConfig:
    """The `station` section of diagrams/replay.yaml.

    episode_path: an in-vivo episode folder, or an ex-vivo session folder with `episode` naming the clip.
    latency_table: the table the control stack's LatencyCompensator uses for this corpus.
    video: decode the endoscope video (False: black frames with the recorded stamps).
    logger_buffer_s: how much logger history each `{arm}_logger` buffer holds.
    """

    kind: str = "replay"
    episode_path: str = ""
    episode: str = ""
    latency_table: str = "diagrams/latency_invivo.yaml"
    video: bool = True
    logger_buffer_s: float = 2.0


class ReplayStation(LeafSystem):
    """Plays an Episode's streams at their recorded times, on the same ports as SimStation.

    .. pydrake_system::

        name: ReplayStation
        input_ports:
        - left_position_command
        - left_jaw_command
        - right_position_command
        - right_jaw_command
        - energy_command
        output_ports:
        - endoscope_image
        - left_logger
        - right_logger
        - left_robot_state
        - right_robot_state
        - pedal

    All times are rebased to the episode start (`t0_s`, the earliest stamp of any stream): a sample stamped
    at host time h becomes visible once the context time reaches h − t0_s and carries that rebased stamp.
    `{arm}_logger` holds the last `logger_buffer_s` of each channel; `endoscope_image` is the newest
    frame (decoded lazily with OpenCV and resized to 320×192, or black in no-video mode);
    `{arm}_robot_state` is NaN (hand-held demonstrations have no robot); `pedal` is the last pedal change.
    The inputs are accepted and ignored. Outputs depend on time only.
    """

    def __init__(self, episode: Episode, video: bool = True, logger_buffer_s: float = 2.0):
        super().__init__()
        self._episode = episode
        self.t0_s = episode.start_time_s
        self.duration_s = episode.end_time_s - self.t0_s
        self._buffer_s = logger_buffer_s
        self._frames_s = np.asarray(episode.frame_times_s, float) - self.t0_s
        self._channels = {arm: {name: LoggerChannelSamples(np.asarray(s.host_time_s, float) - self.t0_s,
                                                           np.asarray(s.board_time_s, float),
                                                           np.asarray(s.values, float))
                                for name, s in episode.loggers[arm].items()} for arm in ARMS}
        self._pedal_s = np.asarray(episode.pedal_times_s, float) - self.t0_s
        self._pedal = np.asarray(episode.pedal_pressed, bool)
        self._video = (open_frames(episode.video_path, (IMAGE_WIDTH, IMAGE_HEIGHT))
                       if video and episode.video_path is not None else None)
        self._black = np.zeros((IMAGE_HEIGHT, IMAGE_WIDTH, 3), np.uint8)
        self._black.setflags(write=False)

        for arm in ARMS:
            self.DeclareVectorInputPort(position_command_port(arm), NUM_JOINTS)
            self.DeclareVectorInputPort(jaw_command_port(arm), 1)
        self.DeclareVectorInputPort(ENERGY_COMMAND, 1)

        time_only = {self.time_ticket()}
        self.DeclareAbstractOutputPort(ENDOSCOPE_IMAGE, lambda: AbstractValue.Make(TimestampedImage()),
                                       self._calc_image, prerequisites_of_calc=time_only)
        for arm in ARMS:
            self.DeclareAbstractOutputPort(
                logger_port(arm), lambda: AbstractValue.Make(LoggerBuffer(episode.generation)),
                lambda context, output, arm=arm: self._calc_logger(context, output, arm),
                prerequisites_of_calc=time_only)
        for arm in ARMS:
            self.DeclareVectorOutputPort(robot_state_port(arm), 2 * NUM_JOINTS, self._calc_robot_state,
                                         prerequisites_of_calc={self.nothing_ticket()})
        self.DeclareAbstractOutputPort(PEDAL, lambda: AbstractValue.Make(TimestampedPedal()),
                                       self._calc_pedal, prerequisites_of_calc=time_only)

    @property
    def episode(self) -> Episode:
        return self._episode

    def frame_times_s(self) -> np.ndarray:
        """Rebased capture stamps of the episode's frames."""
        return self._frames_s

    def _calc_image(self, context, output):
        i = int(np.searchsorted(self._frames_s, context.get_time(), side="right")) - 1
        if i < 0:
            output.set_value(TimestampedImage())
            return
        rgb = self._video.frame(i) if self._video is not None else None
        output.set_value(TimestampedImage(capture_time_s=float(self._frames_s[i]),
                                          rgb=self._black if rgb is None else rgb, frame_index=i))

    def _calc_logger(self, context, output, arm):
        t = context.get_time()
        channels = {}
        for name, s in self._channels[arm].items():
            i1 = int(np.searchsorted(s.host_time_s, t, side="right"))
            i0 = int(np.searchsorted(s.host_time_s, t - self._buffer_s, side="left"))
            channels[name] = LoggerChannelSamples(s.host_time_s[i0:i1], s.board_time_s[i0:i1],
                                                  s.values[i0:i1])
        output.set_value(LoggerBuffer(self._episode.generation, channels))

    def _calc_robot_state(self, context, output: BasicVector):
        output.SetFromVector(np.full(2 * NUM_JOINTS, np.nan))

    def _calc_pedal(self, context, output):
        i = int(np.searchsorted(self._pedal_s, context.get_time(), side="right")) - 1
        output.set_value(TimestampedPedal() if i < 0 else
                         TimestampedPedal(float(self._pedal_s[i]), bool(self._pedal[i])))


def make_replay_station(config: ReplayStationConfig) -> ReplayStation:
    """The station a replay scenario names (episode loaded through lapdrake.corpus.discover)."""
    from lapdrake.corpus.discover import load_episode
    episode = load_episode(Path(config.episode_path), config.episode or None)
    return ReplayStation(episode, video=config.video, logger_buffer_s=config.logger_buffer_s)


def load_replay_station_config(filename: str | Path) -> ReplayStationConfig:
    """The `scenario.station` section of a replay scenario file (unknown keys are rejected)."""
    import yaml
    from pydrake.common.yaml import yaml_load_typed

    station = yaml.safe_load(Path(filename).read_text())["scenario"]["station"]
    return yaml_load_typed(schema=ReplayStationConfig, data=yaml.safe_dump(station))
