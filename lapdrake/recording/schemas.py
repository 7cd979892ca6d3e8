"""JSON schemas of the messages lapdrake writes to MCAP (schema encoding `jsonschema`, message encoding
`json`).

Where Foxglove defines a well-known schema it is used under its own name, so Foxglove's panels read
the channel as they would a Foxglove SDK recording (the well-known schemas are encoding-agnostic):

    foxglove.PoseInFrame       instrument tip poses, `/{arm}/tip_pose`
    foxglove.FrameTransform    the same tip poses as a transform tree, `/tf`
    foxglove.CompressedImage   endoscope frames (JPEG, `data` base64 as Foxglove's JSON encoding wants)
    foxglove.Log               interlock decisions and other events, `/log`

Foxglove has no schema for the rest, so lapdrake defines small ones here (every message carries a
Foxglove-style `timestamp` {sec, nsec} so that the Plot panel can use it):

    lapdrake.RobotState      measured q, v of one arm (rad, rad/s); null where NaN (hand-held replay)
    lapdrake.JointCommand    commanded q of one arm (rad) and its jaw aperture (0 closed ... 1 open)
    lapdrake.Energy          energy request and interlock command (0/1) with the interlock's reason
    lapdrake.StageFlags      named 0/1 flags of the task's stages (grasped, lifted, ...)
    lapdrake.Pedal           the energy pedal, one message per change of state
    lapdrake.InstrumentState an instrument's true trocar coordinates and jaw (robot ground truth)
    lapdrake.ImuSample       one raw IMU sample of an instrument logger (host and board time)
    lapdrake.TofSample       one ToF range sample, metres
    lapdrake.HallSample      one Hall jaw sample (aperture 0..1 and the raw ADC count)

Times inside messages: `timestamp` is the host receive time (the simulation time in simulation);
`board_time_s` is the logger board's own clock, seconds. The MCAP record's `log_time` is the same host
receive time, in nanoseconds.
"""

from __future__ import annotations

import json

from lapdrake.contract import LOGGER_CHANNELS

# --- building blocks (the same shapes Foxglove's own jsonschema files use) --------------------------

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}

_VECTOR3 = {
    "title": "foxglove.Vector3",
    "type": "object",
    "properties": {axis: {"type": "number"} for axis in "xyz"},
    "required": list("xyz"),
}

_QUATERNION = {
    "title": "foxglove.Quaternion",
    "type": "object",
    "properties": {axis: {"type": "number"} for axis in "xyzw"},
    "required": list("xyzw"),
}

_NUMBER_OR_NULL = {"type": ["number", "null"]}


def _timestamp(description: str) -> dict:
    return dict(_TIME, description=description)


# --- Foxglove well-known schemas --------------------------------------------------------------------

POSE_IN_FRAME = "foxglove.PoseInFrame"
FRAME_TRANSFORM = "foxglove.FrameTransform"
COMPRESSED_IMAGE = "foxglove.CompressedImage"
LOG = "foxglove.Log"

# foxglove.Log levels.
LOG_DEBUG, LOG_INFO, LOG_WARNING, LOG_ERROR, LOG_FATAL = 1, 2, 3, 4, 5

# --- lapdrake's own schemas -------------------------------------------------------------------------

ROBOT_STATE = "lapdrake.RobotState"
JOINT_COMMAND = "lapdrake.JointCommand"
ENERGY = "lapdrake.Energy"
STAGE_FLAGS = "lapdrake.StageFlags"
PEDAL = "lapdrake.Pedal"

# Topics that readers look up (the writer's helpers and the recorder use the same names).
ENDOSCOPE_IMAGE_TOPIC = "/endoscope/image"
PEDAL_TOPIC = "/pedal"


def logger_topic(arm: str, channel: str) -> str:
    """`/{arm}/logger/{channel}`: one message per raw logger sample."""
    return f"/{arm}/logger/{channel}"
INSTRUMENT_STATE = "lapdrake.InstrumentState"

# Metadata record of an episode recording (`lapdrake.corpus.mcap_episode`): the facts a replay needs
# that no topic carries (generation, shaft lengths, IMU mount, phase labels), as JSON strings.
EPISODE_METADATA = "lapdrake.episode"
# Written when an episode ends as planned (its duration, or the protocol's own end such as a trocar
# violation): {"ended_by": ..., "sim_s": ...}. A recording without it was stopped early (Ctrl-C, a crash
# after which the writer's finaliser still closed the file) and replays as truncated.
EPISODE_END_METADATA = "lapdrake.episode_end"
# Phase labels known only when the episode ends (a hardware session: the surgeon's phase keypresses),
# written at close: {"phase_boundaries_s": JSON list, "source": "keypress"}. When present it is the
# recording's labelling (it replaces the `lapdrake.episode` record's `phase_boundaries_s`).
PHASE_LABELS_METADATA = "lapdrake.phase_labels"
# Metadata record of a swept-sine identification session (`lapdrake.logger.sweep_recording`).
SWEEP_METADATA = "lapdrake.sweep"


def logger_schema_name(channel: str) -> str:
    """`imu` -> `lapdrake.ImuSample`."""
    return f"lapdrake.{channel.capitalize()}Sample"


_LOGGER_UNITS = {
    "imu": "quaternion (w, x, y, z) of the board in the gravity-referenced world frame; gyro rad/s and "
           "accel m/s² in the board frame",
    "tof": "range from the board down the shaft to the trocar, metres",
    "hall": "jaw aperture estimate 0 (closed) ... 1 (open) and the raw ADC count it came from",
}

SCHEMAS: dict[str, dict] = {
    POSE_IN_FRAME: {
        "title": POSE_IN_FRAME,
        "description": "A timestamped pose for an object or reference frame in 3D space",
        "type": "object",
        "properties": {
            "timestamp": _timestamp("Timestamp of pose"),
            "frame_id": {"type": "string", "description": "Frame of reference for pose position and orientation"},
            "pose": {
                "title": "foxglove.Pose",
                "type": "object",
                "properties": {"position": _VECTOR3, "orientation": _QUATERNION},
                "required": ["position", "orientation"],
            },
        },
        "required": ["timestamp", "frame_id", "pose"],
    },
    FRAME_TRANSFORM: {
        "title": FRAME_TRANSFORM,
        "description": "A transform between two reference frames in 3D space (child pose in parent)",
        "type": "object",
        "properties": {
            "timestamp": _timestamp("Timestamp of transform"),
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": _VECTOR3,
            "rotation": _QUATERNION,
        },
        "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
    },
    COMPRESSED_IMAGE: {
        "title": COMPRESSED_IMAGE,
        "description": "A compressed image",
        "type": "object",
        "properties": {
            "timestamp": _timestamp("Timestamp of image"),
            "frame_id": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
            "format": {"type": "string", "description": "Image format: jpeg, png, webp, avif"},
        },
        "required": ["timestamp", "frame_id", "data", "format"],
    },
    LOG: {
        "title": LOG,
        "description": "A log message",
        "type": "object",
        "properties": {
            "timestamp": _timestamp("Timestamp of log message"),
            "level": {"title": "foxglove.LogLevel", "type": "integer", "minimum": 0, "maximum": 5,
                      "description": "0 unknown, 1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
            "message": {"type": "string"},
            "name": {"type": "string", "description": "Process or node name"},
            "file": {"type": "string"},
            "line": {"type": "integer", "minimum": 0},
        },
        "required": ["timestamp", "level", "message", "name", "file", "line"],
    },
    ROBOT_STATE: {
        "title": ROBOT_STATE,
        "description": "Measured joint positions q (rad) and velocities v (rad/s) of one FR3 arm; null "
                       "entries where the station has none (NaN, e.g. replay of hand-held demonstrations)",
        "type": "object",
        "properties": {
            "timestamp": _timestamp("Host receive time"),
            "arm": {"type": "string", "enum": ["left", "right"]},
            "q": {"type": "array", "items": _NUMBER_OR_NULL, "minItems": 7, "maxItems": 7},
            "v": {"type": "array", "items": _NUMBER_OR_NULL, "minItems": 7, "maxItems": 7},
        },
        "required": ["timestamp", "arm", "q", "v"],
    },
    JOINT_COMMAND: {
        "title": JOINT_COMMAND,
        "description": "Commanded joint positions (rad) of one FR3 arm and the instrument's jaw aperture "
                       "command (0 closed ... 1 open); either may be null when that port is unconnected",
        "type": "object",
        "properties": {
            "timestamp": _timestamp("Host time the command was sent"),
            "arm": {"type": "string", "enum": ["left", "right"]},
            "position": {"type": ["array", "null"], "items": _NUMBER_OR_NULL},
            "jaw": _NUMBER_OR_NULL,
        },
        "required": ["timestamp", "arm", "position", "jaw"],
    },
    ENERGY: {
        "title": ENERGY,
        "description": "Energy channel: the policy's request and the interlock's command (0/1, null when "
                       "not connected) and, when known, the interlock's reason for the grant or denial",
        "type": "object",
        "properties": {
            "timestamp": _timestamp("Host time"),
            "request": _NUMBER_OR_NULL,
            "command": _NUMBER_OR_NULL,
            "reason": {"type": "string"},
        },
        "required": ["timestamp", "request", "command", "reason"],
    },
    STAGE_FLAGS: {
        "title": STAGE_FLAGS,
        "description": "Named 0/1 flags of the task's stages",
        "type": "object",
        "properties": {
            "timestamp": _timestamp("Host time"),
            "flags": {"type": "object", "additionalProperties": {"type": "boolean"}},
        },
        "required": ["timestamp", "flags"],
    },
    PEDAL: {
        "title": PEDAL,
        "description": "The energy pedal: one message per change of state, stamped at the change",
        "type": "object",
        "properties": {
            "timestamp": _timestamp("Host time of the change"),
            "pressed": {"type": "boolean"},
        },
        "required": ["timestamp", "pressed"],
    },
    INSTRUMENT_STATE: {
        "title": INSTRUMENT_STATE,
        "description": "An instrument's state in trocar coordinates from the robot's kinematics: roll, "
                       "depression, heading (rad), depth of the tip below the trocar (m), jaw aperture "
                       "(0 closed ... 1 open)",
        "type": "object",
        "properties": {
            "timestamp": _timestamp("Host time of the joint state it was computed from"),
            "arm": {"type": "string", "enum": ["left", "right"]},
            **{name: {"type": "number"} for name in ("roll", "depression", "heading", "depth", "jaw")},
        },
        "required": ["timestamp", "arm", "roll", "depression", "heading", "depth", "jaw"],
    },
}

for _channel, _fields in LOGGER_CHANNELS.items():
    SCHEMAS[logger_schema_name(_channel)] = {
        "title": logger_schema_name(_channel),
        "description": f"One {_channel} sample of an instrument-state logger: {_LOGGER_UNITS.get(_channel, '')}",
        "type": "object",
        "properties": dict(
            {"timestamp": _timestamp("Host receive time (earliest receive point)"),
             "arm": {"type": "string", "enum": ["left", "right"]},
             "board_time_s": {"type": "number", "description": "The board's own clock, seconds"}},
            **{field: _NUMBER_OR_NULL for field in _fields}),
        "required": ["timestamp", "arm", "board_time_s", *_fields],
    }


def schema_bytes(name: str) -> bytes:
    """The schema record's data for `name` (UTF-8 JSON)."""
    return json.dumps(SCHEMAS[name], sort_keys=True).encode()
