"""The in-memory episode every corpus reader returns and every writer takes.

Times are host times (seconds, the recording host's clock at the earliest receive point), exactly as
stored; `Episode.start_time_s` is the origin a ReplayStation rebases them to.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from lapdrake.contract import PHASES


class CorpusError(Exception):
    """An episode that cannot be read; the message is the reason a batch reports before skipping it."""


@dataclasses.dataclass(frozen=True)
class ReadOptions:
    """How a corpus is read (one set per command run, so per corpus).

    follow_links: read files and folders that link outside the corpus folder (else the episode is
        refused, naming the link; `lapdrake corpus check` lists them either way).
    imu_shaft_axis: which board axis runs down the shaft: "auto" recovers it per board from
        `rcm_position` (corpus.quirks.check_shaft_axis) and corrects a consistent episode; "+x" … "-z"
        is the corpus's mount as the user knows it (the per-corpus override).
    """

    follow_links: bool = False
    imu_shaft_axis: str = "auto"

    @staticmethod
    def add_arguments(parser) -> None:
        """--follow-links and --imu-shaft-axis, for a command that reads a corpus."""
        from lapdrake.corpus.quirks import SHAFT_AXES
        parser.add_argument("--follow-links", action="store_true",
                            help="read files and folders that link outside the corpus folder (else such "
                                 "episodes are refused, naming the link)")
        parser.add_argument("--imu-shaft-axis", choices=("auto", *SHAFT_AXES), default="auto",
                            help="the logger board axis that runs down the shaft, for this corpus (default auto: "
                                 "recovered per board from rcm_position and corrected when consistent; else +z)")

    @staticmethod
    def from_arguments(args) -> "ReadOptions":
        return ReadOptions(follow_links=bool(getattr(args, "follow_links", False)),
                           imu_shaft_axis=getattr(args, "imu_shaft_axis", "auto") or "auto")


@dataclasses.dataclass
class Episode:
    """One recorded attempt at the procedure.

    loggers: arm -> {channel: LoggerChannelSamples} with channels keyed as contract.LOGGER_CHANNELS.
    frame_times_s: host capture time of each endoscope frame (frame i is video frame i).
    video_path: the endoscope video, or None when the episode has none (no-video replay).
    pedal_times_s, pedal_pressed: host time of each pedal change and the state after it.
    phase_boundaries_s: len(PHASES) + 1 host times, phase i spans [b_i, b_{i+1}); None when unlabelled.
    metadata: generation-specific facts the compensator needs: `shaft_length_m` (arm -> m),
        `imu_mount_roll_rad` (the IMU's mount roll about the shaft), `board_ids` (arm -> id),
        `side_source` (where the arm ↔ board assignment came from), `repairs` (quirks repaired on
        reading, e.g. a recovered Hall saturation), `source` (path read from).
    extras: arm -> {name: array} layout fields lapdrake does not interpret but writes back unchanged.
    issues: problems the reader found that make the episode unfit (e.g. "truncated: ..."); the
        quality filter turns them into reasons.
    """

    name: str
    generation: str
    loggers: dict
    frame_times_s: np.ndarray
    video_path: Path | None = None
    pedal_times_s: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    pedal_pressed: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, bool))
    phase_boundaries_s: np.ndarray | None = None
    metadata: dict = dataclasses.field(default_factory=dict)
    extras: dict = dataclasses.field(default_factory=dict)
    issues: tuple = ()

    @property
    def start_time_s(self) -> float:
        """The earliest stamp of any stream (frames and logger samples)."""
        times = [self.frame_times_s[:1]] + [
            c.host_time_s[:1] for arm in self.loggers.values() for c in arm.values()]
        times = np.concatenate(times)
        return float(np.min(times)) if len(times) else 0.0

    @property
    def end_time_s(self) -> float:
        times = [self.frame_times_s[-1:]] + [
            c.host_time_s[-1:] for arm in self.loggers.values() for c in arm.values()]
        times = np.concatenate(times)
        return float(np.max(times)) if len(times) else 0.0

    @property
    def duration_s(self) -> float:
        return self.end_time_s - self.start_time_s

    def shaft_length_m(self, arm: str) -> float:
        return float(self.metadata.get("shaft_length_m", {}).get(arm, DEFAULT_SHAFT_LENGTH_M))

    @property
    def imu_mount_roll_rad(self) -> float:
        return float(self.metadata.get("imu_mount_roll_rad", 0.0))

    def pedal_at(self, t_s: np.ndarray) -> np.ndarray:
        """Pedal state (0/1) at host times t_s: the state after the last change at or before t."""
        t_s = np.asarray(t_s, float)
        if len(self.pedal_times_s) == 0:
            return np.zeros(t_s.shape)
        i = np.searchsorted(self.pedal_times_s, t_s, side="right") - 1
        pressed = np.asarray(self.pedal_pressed, float)
        return np.where(i >= 0, pressed[np.clip(i, 0, None)], 0.0)


# Board-to-tip shaft length ℓ when a recording does not say (a 330 mm laparoscopic instrument with the
# board about 30 mm above the handle end of the shaft).
DEFAULT_SHAFT_LENGTH_M = 0.30


def check_phase_boundaries(boundaries) -> np.ndarray | None:
    """The boundaries as an array if they are a complete, increasing labelling, else None."""
    if boundaries is None:
        return None
    try:
        b = np.asarray(boundaries, float).reshape(-1)
    except (TypeError, ValueError):
        return None
    if len(b) != len(PHASES) + 1 or not np.all(np.isfinite(b)) or np.any(np.diff(b) < 0):
        return None
    return b


# The released corpora's phase vocabularies (CORPORA.md) onto lapdrake's four phases (contract.PHASES).
# Ex vivo labels a `preparing` segment before the procedure; it is not a phase of the policy and is dropped.
PHASE_VOCABULARY = {
    "exvivo": {"grasp_approach": "grasp_approach", "lift": "lift", "cut_approach": "cut_approach",
               "cut": "cut", "preparing": None},
    "invivo": {"grasper_approach": "grasp_approach", "appendix_lift": "lift", "cut_approach": "cut_approach",
               "appendix_cut": "cut"},
}


def boundaries_from_steps(steps, generation: str) -> tuple[np.ndarray | None, list[str]]:
    """Phase boundaries (len(PHASES) + 1 host times) from released `steps` segments `{step, t0, t1, ...}`.

    Phase i spans [t0 of its first segment, t0 of phase i + 1); the last boundary is the cut's last t1.
    Returns (None, problems) when a phase is missing, a step name is unknown, or times are not finite
    or out of order; problems say why, for the episode's report.
    """
    vocabulary = PHASE_VOCABULARY[generation]
    starts, ends, problems = {}, {}, []
    for segment in steps or []:
        try:
            name, t0, t1 = segment["step"], float(segment["t0"]), float(segment["t1"])
        except (KeyError, TypeError, ValueError):
            problems.append(f"unreadable label segment {segment!r}")
            continue
        if name not in vocabulary:
            problems.append(f"unknown phase label {name!r}")
            continue
        phase = vocabulary[name]
        if phase is None:
            continue
        starts[phase] = min(starts.get(phase, np.inf), t0)
        ends[phase] = max(ends.get(phase, -np.inf), t1)
    missing = [p for p in PHASES if p not in starts]
    if missing:
        problems.append(f"missing phases {missing}")
        return None, problems
    b = check_phase_boundaries([starts[p] for p in PHASES] + [ends[PHASES[-1]]])
    if b is None:
        problems.append("phase segments out of order or not finite")
    return b, problems


def steps_from_boundaries(boundaries, frame_times_s, generation: str) -> list[dict]:
    """The inverse of boundaries_from_steps: one released `{step, f0, f1, t0, t1}` segment per phase,
    named in the generation's vocabulary, frame indices into the clip."""
    names = {phase: name for name, phase in PHASE_VOCABULARY[generation].items() if phase is not None}
    frame_times_s = np.asarray(frame_times_s, float)
    steps = []
    for i, phase in enumerate(PHASES):
        t0, t1 = float(boundaries[i]), float(boundaries[i + 1])
        f0, f1 = (int(np.clip(np.searchsorted(frame_times_s, t), 0, max(len(frame_times_s) - 1, 0)))
                  for t in (t0, t1))
        steps.append({"step": names[phase], "f0": f0, "f1": f1, "t0": t0, "t1": t1})
    return steps
