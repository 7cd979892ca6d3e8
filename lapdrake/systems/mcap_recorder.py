"""McapRecorder: records the station's and the control stack's signals to an MCAP file."""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from lapdrake import contract
from lapdrake.recording import schemas
from lapdrake.recording.mcap_writer import McapWriter
from lapdrake.contract import ImmutableValue

ENERGY_REQUEST = "energy_request"
ENERGY_DECISION = "energy_decision"
STAGES = "stages"


def tip_pose_port(arm: str) -> str:
    """AbstractValue[RigidTransform] X_WE: the instrument tip E in the world."""
    return f"{arm}_tip_pose"


@dataclasses.dataclass(frozen=True)
class _Watermarks(ImmutableValue):
    """What the state-rate publish has recorded already: the newest recorded host time per (arm,
    logger channel) and the time of the last logged interlock decision."""

    logger: tuple = ()  # ((arm, channel, host_time_s), ...)
    decision_time_s: float = -math.inf
    pedal_time_s: float = -math.inf


    def logger_time(self, arm: str, channel: str) -> float:
        for a, c, t in self.logger:
            if a == arm and c == channel:
                return t
        return -math.inf


class McapRecorder(LeafSystem):
    """
    .. pydrake_system::

        name: McapRecorder
        input_ports:
        - left_robot_state (optional)
        - left_tip_pose (optional)
        - left_position_command (optional)
        - left_jaw_command (optional)
        - left_logger (optional)
        - right_robot_state (optional)
        - right_tip_pose (optional)
        - right_position_command (optional)
        - right_jaw_command (optional)
        - right_logger (optional)
        - energy_request (optional)
        - energy_command (optional)
        - energy_decision (optional)
        - stages (optional)
        - endoscope_image (optional)
        - pedal (optional)

    Writes what its connected inputs carry to an MCAP file (see `lapdrake.recording.schemas` for the
    topics and schemas); an unconnected input is simply not recorded. Rates:

    - every `state_period_s` (default 10 ms, 100 Hz), a publish event writes `/{arm}/robot_state`
      (`{arm}_robot_state`, BasicVector(14) q then v), `/{arm}/tip_pose` and `/tf`
      (`{arm}_tip_pose`, AbstractValue[RigidTransform] X_WE), `/{arm}/command`
      (`{arm}_position_command` (7) and `{arm}_jaw_command` (1)), `/energy` (`energy_request`,
      `energy_command`, each BasicVector(1), with the reason of `energy_decision`, an
      AbstractValue[InterlockDecision]), `/stages` (`stages`, BasicVector of 0/1 flags named by
      `stage_names`), and the logger samples of `{arm}_logger` (AbstractValue[LoggerBuffer]) that are
      newer than those already recorded, on `/{arm}/logger/{channel}`; and each new grant or denial of
      `energy_decision` as a foxglove.Log on `/log`, and each change of `pedal`
      (AbstractValue[TimestampedPedal]) on `/pedal`, stamped with the change's host time;
    - every `image_period_s` (default 1/30 s), a publish event writes `endoscope_image`
      (AbstractValue[TimestampedImage]) as JPEG on `/endoscope/image`, when its frame is new.

    What has been recorded (per logger channel, the newest host time; the last frame's capture time;
    the last decision's time) is abstract state, advanced by periodic unrestricted updates at the same
    rates. The Simulator dispatches a time's publish events before its update events (publish ends a
    step, updates begin the next), so the publish at t writes what arrived after the update at t − period
    saw, and every sample is written exactly once while the buffer holds at least one period of samples.

    `log_time` is the simulation time for states and commands (the host time on hardware), the
    sample's host receive time for logger samples and the frame's capture time for images.

    `episode_metadata` (name -> JSON string, see `lapdrake.corpus.mcap_episode.episode_metadata`) is
    written as the `lapdrake.episode` metadata record, which makes the file an episode that
    `lapdrake replay` reads like the HDF5 layouts.

    The recorder owns the `McapWriter` it creates from a path (`close()` finishes the file; so does the
    writer's finaliser at exit); a writer passed in stays the caller's to close.
    """

    def __init__(self, writer: McapWriter | str | os.PathLike, *, arms: Sequence[str] = contract.ARMS,
                 stage_names: Sequence[str] = (), state_period_s: float = 0.01,
                 image_period_s: float = 1.0 / 30.0, jpeg_quality: int = 85,
                 episode_metadata: dict[str, str] | None = None):
        LeafSystem.__init__(self)
        self._owns_writer = not isinstance(writer, McapWriter)
        metadata = {schemas.EPISODE_METADATA: episode_metadata} if episode_metadata else None
        if self._owns_writer:
            self._writer = McapWriter(writer, metadata=metadata)
        else:
            self._writer = writer
            for name, data in (metadata or {}).items():
                writer.write_metadata(name, data)
        self._arms = tuple(arms)
        self._stage_names = tuple(stage_names)
        self._jpeg_quality = int(jpeg_quality)

        self._ports = {}
        for arm in self._arms:
            self._ports[contract.robot_state_port(arm)] = self.DeclareVectorInputPort(
                contract.robot_state_port(arm), 2 * contract.NUM_JOINTS)
            self._ports[tip_pose_port(arm)] = self.DeclareAbstractInputPort(
                tip_pose_port(arm), AbstractValue.Make(RigidTransform()))
            self._ports[contract.position_command_port(arm)] = self.DeclareVectorInputPort(
                contract.position_command_port(arm), contract.NUM_JOINTS)
            self._ports[contract.jaw_command_port(arm)] = self.DeclareVectorInputPort(
                contract.jaw_command_port(arm), 1)
            self._ports[contract.logger_port(arm)] = self.DeclareAbstractInputPort(
                contract.logger_port(arm), AbstractValue.Make(contract.LoggerBuffer()))
        self._ports[ENERGY_REQUEST] = self.DeclareVectorInputPort(ENERGY_REQUEST, 1)
        self._ports[contract.ENERGY_COMMAND] = self.DeclareVectorInputPort(contract.ENERGY_COMMAND, 1)
        self._ports[ENERGY_DECISION] = self.DeclareAbstractInputPort(
            ENERGY_DECISION, AbstractValue.Make(_default_decision()))
        self._ports[STAGES] = self.DeclareVectorInputPort(STAGES, max(len(self._stage_names), 1))
        self._ports[contract.ENDOSCOPE_IMAGE] = self.DeclareAbstractInputPort(
            contract.ENDOSCOPE_IMAGE, AbstractValue.Make(contract.TimestampedImage()))
        self._ports[contract.PEDAL] = self.DeclareAbstractInputPort(
            contract.PEDAL, AbstractValue.Make(contract.TimestampedPedal()))

        # Two abstract states, one per event rate: when both updates fall at the same time, each
        # handler writes only its own.
        self._watermarks = self.DeclareAbstractState(AbstractValue.Make(_Watermarks()))
        # Capture time of the last recorded endoscope frame.
        self._image_mark = self.DeclareAbstractState(AbstractValue.Make(-math.inf))
        self.DeclarePeriodicPublishEvent(state_period_s, 0.0, self._publish_states)
        self.DeclarePeriodicUnrestrictedUpdateEvent(state_period_s, 0.0, self._advance_state_watermarks)
        self.DeclarePeriodicPublishEvent(image_period_s, 0.0, self._publish_image)
        self.DeclarePeriodicUnrestrictedUpdateEvent(image_period_s, 0.0, self._advance_image_watermark)

    @property
    def writer(self) -> McapWriter:
        return self._writer

    def close(self, ended_by: str | None = None, sim_s: float | None = None,
              phase_labels: dict | None = None) -> None:
        """Finishes the file if this recorder opened it, else flushes the caller's writer. `ended_by`
        (the episode ended as planned, e.g. "duration") is recorded as the end-of-episode metadata; a
        recording closed without it (interrupted) reads back as truncated. `phase_labels`
        ({"phase_boundaries_s": [...], "source": ...}, e.g. the surgeon's keypresses on hardware) is
        written as the `lapdrake.phase_labels` record."""
        if phase_labels is not None:
            import json
            from lapdrake.recording.schemas import PHASE_LABELS_METADATA
            self._writer.write_metadata(PHASE_LABELS_METADATA, {k: json.dumps(v) for k, v in phase_labels.items()})
        if ended_by is not None:
            from lapdrake.recording.schemas import EPISODE_END_METADATA
            self._writer.write_metadata(EPISODE_END_METADATA, {"ended_by": ended_by, "sim_s": sim_s})
        if self._owns_writer:
            self._writer.close()
        else:
            self._writer.flush()

    # --- helpers --------------------------------------------------------------------------------

    def _connected(self, name: str, context) -> bool:
        return self._ports[name].HasValue(context)

    def _vector(self, name: str, context) -> np.ndarray | None:
        return self._ports[name].Eval(context) if self._connected(name, context) else None

    def _marks(self, context) -> _Watermarks:
        return context.get_abstract_state(self._watermarks).get_value()

    # --- events ---------------------------------------------------------------------------------

    def _publish_states(self, context):
        if self._writer.closed:
            return
        t = float(context.get_time())
        w = self._writer
        marks = self._marks(context)
        for arm in self._arms:
            state = self._vector(contract.robot_state_port(arm), context)
            if state is not None:
                w.write_robot_state(arm, state[:contract.NUM_JOINTS], state[contract.NUM_JOINTS:], t)
            if self._connected(tip_pose_port(arm), context):
                X_WE = self._ports[tip_pose_port(arm)].Eval(context)
                w.write_pose(f"/{arm}/tip_pose", X_WE, t, frame_id="world")
                w.write_transform("world", f"{arm}_tip", X_WE, t)
            position = self._vector(contract.position_command_port(arm), context)
            jaw = self._vector(contract.jaw_command_port(arm), context)
            if position is not None or jaw is not None:
                w.write_joint_command(arm, position, None if jaw is None else float(jaw[0]), t)
            if self._connected(contract.logger_port(arm), context):
                buffer = self._ports[contract.logger_port(arm)].Eval(context)
                for channel, samples in buffer.channels.items():
                    w.write_logger_samples(arm, channel, samples, marks.logger_time(arm, channel))

        request = self._vector(ENERGY_REQUEST, context)
        command = self._vector(contract.ENERGY_COMMAND, context)
        decision = (self._ports[ENERGY_DECISION].Eval(context)
                    if self._connected(ENERGY_DECISION, context) else None)
        if request is not None or command is not None or decision is not None:
            w.write_energy(None if request is None else float(request[0]),
                           None if command is None else float(command[0]), t,
                           reason="" if decision is None else str(decision.reason))
        if decision is not None and decision.reason != "IDLE" and decision.time_s > marks.decision_time_s:
            level = schemas.LOG_INFO if decision.granted else schemas.LOG_WARNING
            w.write_log(f"energy {'granted' if decision.granted else 'denied'}: {decision.reason}",
                        decision.time_s, level=level, name="energy_interlock")

        stages = self._vector(STAGES, context)
        if stages is not None and self._stage_names:
            w.write_stages(self._stage_names, stages, t)

        if self._connected(contract.PEDAL, context):
            pedal = self._ports[contract.PEDAL].Eval(context)
            if pedal.host_time_s > marks.pedal_time_s:
                w.write_pedal(pedal.pressed, pedal.host_time_s)

    def _advance_state_watermarks(self, context, state):
        marks = self._marks(context)
        logger = list(marks.logger)
        for arm in self._arms:
            if not self._connected(contract.logger_port(arm), context):
                continue
            buffer = self._ports[contract.logger_port(arm)].Eval(context)
            for channel, samples in buffer.channels.items():
                if len(samples):
                    newest = max(float(samples.host_time_s[-1]), marks.logger_time(arm, channel))
                    logger = [e for e in logger if (e[0], e[1]) != (arm, channel)] + [(arm, channel, newest)]
        decision_time_s = marks.decision_time_s
        if self._connected(ENERGY_DECISION, context):
            decision = self._ports[ENERGY_DECISION].Eval(context)
            if decision.reason != "IDLE":
                decision_time_s = max(decision_time_s, float(decision.time_s))
        pedal_time_s = marks.pedal_time_s
        if self._connected(contract.PEDAL, context):
            pedal_time_s = max(pedal_time_s, float(self._ports[contract.PEDAL].Eval(context).host_time_s))
        state.get_mutable_abstract_state(self._watermarks).set_value(
            dataclasses.replace(marks, logger=tuple(logger), decision_time_s=decision_time_s,
                                pedal_time_s=pedal_time_s))

    def _publish_image(self, context):
        if self._writer.closed or not self._connected(contract.ENDOSCOPE_IMAGE, context):
            return
        image = self._ports[contract.ENDOSCOPE_IMAGE].Eval(context)
        if image.capture_time_s > context.get_abstract_state(self._image_mark).get_value():
            self._writer.write_image(schemas.ENDOSCOPE_IMAGE_TOPIC, image.rgb, float(image.capture_time_s),
                                     frame_id="endoscope", jpeg_quality=self._jpeg_quality)

    def _advance_image_watermark(self, context, state):
        if not self._connected(contract.ENDOSCOPE_IMAGE, context):
            return
        capture_time_s = float(self._ports[contract.ENDOSCOPE_IMAGE].Eval(context).capture_time_s)
        if capture_time_s > context.get_abstract_state(self._image_mark).get_value():
            state.get_mutable_abstract_state(self._image_mark).set_value(capture_time_s)


def _default_decision():
    """The model value of `energy_decision`: the interlock's InterlockDecision."""
    from lapdrake.systems.control.energy_interlock import InterlockDecision

    return InterlockDecision()
