"""ReplayStation: plays a recorded Episode on the station port contract, at the recorded times."""

from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from lapdrake.contract import (ARMED, ARMS, ENDOSCOPE_IMAGE, ENERGY_COMMAND, IMAGE_HEIGHT, IMAGE_WIDTH,
                               NUM_JOINTS, OPERATOR_ENABLE, PEDAL, LoggerBuffer, LoggerChannelSamples, TimestampedImage,
                               TimestampedPedal, jaw_command_port, logger_port, position_command_port,
                               robot_state_port)
from lapdrake.corpus.episode import Episode
from lapdrake.corpus.video import open_frames
from lapdrake.phases import phase_channels
from lapdrake.stations.config import ReplayStation as ReplayStationConfig
from lapdrake.stations.rig import Rig, RigConfig, resolve_rig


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
        - armed
        - operator_enable
        - oracle_phase

    All times are rebased to the episode start (`t0_s`, the earliest stamp of any stream): a sample stamped
    at host time h becomes visible once the context time reaches h − t0_s and carries that rebased stamp.
    `{arm}_logger` holds the last `logger_buffer_s` of each channel; `endoscope_image` is the newest
    frame (decoded lazily with OpenCV and resized to 320×192, or black in no-video mode);
    `{arm}_robot_state` is NaN (hand-held demonstrations have no robot); `pedal` is the last pedal change;
    `armed` and `operator_enable` are the fixed switches given (a replay energises nothing by default).
    `oracle_phase` (not a contract port: labels exist only for a labelled recording, as truth exists
    only in simulation) is the recorded phase [ordinal, fraction, time to boundary], zeros when unlabelled.
    The inputs are accepted and ignored. Outputs depend on time only.
    """

    def __init__(self, episode: Episode, video: bool = True, logger_buffer_s: float = 2.0,
                 armed: bool = False, operator_enable: bool = False):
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
        for name, value in ((ARMED, armed), (OPERATOR_ENABLE, operator_enable)):
            self.DeclareVectorOutputPort(
                name, 1, lambda context, output, v=float(bool(value)): output.SetAtIndex(0, v),
                prerequisites_of_calc={self.nothing_ticket()})
        boundaries = episode.phase_boundaries_s
        self._phase_boundaries_s = None if boundaries is None else np.asarray(boundaries, float) - self.t0_s
        self.DeclareVectorOutputPort("oracle_phase", 3, self._calc_phase, prerequisites_of_calc=time_only)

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

    def _calc_phase(self, context, output: BasicVector):
        if self._phase_boundaries_s is None:
            output.SetFromVector(np.zeros(3))
            return
        phase, fraction, to_boundary = phase_channels(context.get_time(), self._phase_boundaries_s)
        output.SetFromVector([float(phase[0]), float(fraction[0]), float(to_boundary[0])])

    def _calc_pedal(self, context, output):
        i = int(np.searchsorted(self._pedal_s, context.get_time(), side="right")) - 1
        output.set_value(TimestampedPedal() if i < 0 else
                         TimestampedPedal(float(self._pedal_s[i]), bool(self._pedal[i])))


def make_replay_station(config: ReplayStationConfig, rig_config: RigConfig | None = None,
                        episode: Episode | None = None) -> tuple[ReplayStation, Rig]:
    """The station a replay scenario names, and the rig it reports (the recording's generation, shaft
    lengths, IMU mount and board ids over the scenario's rig). The episode is loaded through
    lapdrake.corpus.discover unless given."""
    from lapdrake.contract import ScenarioError
    if episode is None:
        from lapdrake.corpus.discover import load_episode
        if not config.episode_path:
            raise ScenarioError("scenario key `station.episode_path` is empty: name the recording to replay")
        episode = load_episode(Path(config.episode_path), config.episode or None)
    # The same values offline export uses (corpus.export.params_for_episode), so replayed observations
    # equal the exported training pairs.
    rig = resolve_rig(rig_config or RigConfig(), generation=episode.generation,
                      imu_mount_roll_rad=episode.imu_mount_roll_rad,
                      shaft_length_m={arm: episode.shaft_length_m(arm) for arm in ARMS},
                      board_ids=(episode.metadata or {}).get("board_ids"))
    station = ReplayStation(episode, video=config.video, logger_buffer_s=config.logger_buffer_s,
                            armed=config.operator.armed, operator_enable=config.operator.operator_enable)
    return station, rig
