"""Synthetic demonstration corpora from the scripted surgeon, in the released layouts (docs/design.md §9).

The library behind `lapdrake demos`. Each episode simulates the whole diagram (SimStation under the
control stack, driven by the scripted surgeon) and records what a demonstration recording holds: every
logger sample of both arms, every endoscope frame, the pedal changes and the phase labels. The episode
is then written through the corpus writers of the layout, so `lapdrake.corpus` reads real and synthetic
corpora with one reader:

- `invivo`: one episode folder per demonstration, `<out>/batch_0000/<yyyymmdd_hhmmss>/`
  (corpus.invivo.write_invivo_episode): the boards' clocks mapped to host time as the release maps
  them (`timestamp`, `<group>/t`), the receive times kept as `pc_recv`.
- `exvivo`: one corpus folder, `<out>/MCU/…`, `<out>/Blackmagic/…`, `<out>/labels/…`
  (corpus.exvivo.write_exvivo_episode), each demonstration's files named after its start time.

Host times are absolute (Unix epoch seconds, as in the release): demonstration `seed` starts at
`EPOCH_S[layout] + seed · episode_spacing_s(duration)`, so its name depends on its seed alone and a run
that stops can be resumed: an episode already on disk is not simulated again. Board clocks keep their
own time since boot.

How each stream is collected: by the diagram itself. record_demo builds it with a
DemonstrationCollector (lapdrake.systems.sim.demonstration_collector), which gathers the streams into its
Context every half camera period and is read once, as the diagram's `demonstration` output, when the
episode ends; the episode runner's callback only reports progress and ends a trocar violation.

- Logger: the station's `{arm}_logger` port holds only the newest ~2 s, so each collection (well under
  the buffer) appends the samples whose host time is newer than the last one gathered on that channel.
  A collection that finds its last sample already evicted raises SamplesLost: samples would have been lost.
- A sample sent before its sensor's first reading (NaN: the firmware model's first Hall value can come
  before the first ADC window) is not written; a logger file holds no NaN in these channels.
- Ex vivo the logger logs one 60 Hz row per main-loop tick with the newest value of every channel
  (`shared_log_rows`). The ex-vivo firmware model already sends one packet per tick carrying all three
  channels, so the resampling is the identity except that the rows before the first ToF range (no
  `dist` yet) are dropped.
- Endoscope: one frame per new `frame_index` of `endoscope_image` (a gap raises SamplesLost), kept as
  the raw pixels; the mp4 is written with OpenCV (corpus.video.write_mp4) as soon as the episode ends, so
  only one episode's frames are held in memory.
- Pedal: the station's `pedal` (the energy delivered through the interlock), one entry per change of
  state. The interlock decides every 100 ms, so a half-camera-period collection cannot miss a change.
- Phases: the surgeon plan's `phase_boundaries_s`, cut at the episode's end (a released labelling never
  runs past its recording).

Metadata the readers keep: the shaft length ℓ per arm (the instrument geometry's `board_to_tip_m`), the
board ids (`sim_<arm>`) and, through the layout, the IMU mount roll (ex vivo π, in vivo 0; the
firmware model's mount must match what the layout's reader assumes). The ToF's uncalibrated range offset
(`tof.range_offset_m` of the logger parameters, ex vivo +4 mm, in vivo −3 mm) is recorded as the sensor
reports it, as in the released corpora, so `ℓ − range` reads that much off the true depth.

Episodes that end in a trocar violation are not demonstrations: they are reported and not written.
"""

from __future__ import annotations

import dataclasses
import sys
import time
import warnings
from pathlib import Path
from typing import Callable

import numpy as np

from lapdrake.contract import ARMS, LoggerChannelSamples
from lapdrake.corpus import exvivo, invivo
from lapdrake.corpus.episode import Episode
from lapdrake.logger.params import LoggerParams, load_logger_params
from lapdrake.scenario import Scenario
from lapdrake.stations.rig import sim_board_id as board_id

LAYOUTS = ("exvivo", "invivo")
# Where the synthetic corpora sit on the host clock: the ex-vivo recording day of the release's labels
# file (2026-07-12, 09:00 UTC) and an operating-room morning (2026-09-15, 09:00 UTC).
EPOCH_S = {"exvivo": 1783846800.0, "invivo": 1789462800.0}
# The IMU mount roll each layout's reader assumes (it is not stored in the files).
READER_MOUNT_ROLL_RAD = {"exvivo": exvivo.IMU_MOUNT_ROLL_RAD, "invivo": 0.0}
# Least pause between two demonstrations on the host clock.
SESSION_GAP_S = 5.0
_TROCAR_VIOLATION = "trocar_violation"


def episode_spacing_s(duration_s: float) -> float:
    """Host-clock distance between the starts of consecutive seeds: whole minutes, at least the episode
    and SESSION_GAP_S."""
    return 60.0 * np.ceil((duration_s + SESSION_GAP_S) / 60.0)


def episode_start_s(layout: str, seed: int, duration_s: float) -> float:
    return EPOCH_S[layout] + seed * episode_spacing_s(duration_s)


def episode_name(layout: str, seed: int, duration_s: float) -> str:
    """The released layouts name an episode by its start time, `yyyymmdd_hhmmss`."""
    return exvivo.episode_stamp(episode_start_s(layout, seed, duration_s))


def episode_written(out_dir: Path, layout: str, name: str) -> bool:
    """Whether a demonstration is already complete on disk (its last file is written last)."""
    if layout == "invivo":
        return (out_dir / INVIVO_BATCH / name / "session.json").exists()
    return exvivo.ExvivoCorpus(out_dir).labels.get(name) is not None


INVIVO_BATCH = "batch_0000"


@dataclasses.dataclass
class DemoRecording:
    """One simulated demonstration before it is written.

    episode: the Episode as the writers take it (host times are simulation times).
    frames: RGB uint8 endoscope frames, frame i captured at episode.frame_times_s[i].
    fps: the endoscope frame rate.
    truth_time_s, truth_state: the simulator's true instrument state at each step, per arm (N, 5)
        [roll, depression, heading, depth_m, jaw] (InstrumentStateSensor), for checks against the logger.
    ended_by: "duration", "trocar violation" or "simulator error: …" (lapdrake.episode_runner.simulator_error).
    sim_s: simulated seconds (the episode's length in simulation time).
    wall_s: wall-clock seconds the simulation took.
    """

    episode: Episode
    frames: list
    fps: float
    truth_time_s: np.ndarray
    truth_state: dict
    ended_by: str
    sim_s: float
    wall_s: float
    logger_params: LoggerParams | None = None


def _sent_values(samples: LoggerChannelSamples) -> LoggerChannelSamples:
    """A channel's samples less those that carry no value yet (NaN: sent before the sensor's first
    reading), which a logger file does not hold."""
    ok = np.all(np.isfinite(np.asarray(samples.values, float)), axis=1)
    if ok.all():
        return samples
    return LoggerChannelSamples(samples.host_time_s[ok], samples.board_time_s[ok], samples.values[ok])


def shared_log_rows(channels: dict, row_channel: str = "imu") -> dict:
    """Channels resampled onto shared log rows: one row per `row_channel` sample, each channel's newest
    value at that row's host time (how the ex-vivo USB logger logs: one 60 Hz line with every channel).

    Rows before every channel has a first sample are dropped. Board stamps are the row's. When the
    channels already share host times (the ex-vivo firmware model) this only drops those leading rows.
    """
    rows = channels[row_channel]
    host, board = np.asarray(rows.host_time_s, float), np.asarray(rows.board_time_s, float)
    starts = [c.host_time_s[0] for c in channels.values() if len(c)]
    if len(starts) < len(channels):
        return {name: LoggerChannelSamples.empty(name) for name in channels}
    keep = host >= max(starts)
    host, board = host[keep], board[keep]
    out = {}
    for name, c in channels.items():
        i = np.searchsorted(c.host_time_s, host, side="right") - 1
        out[name] = LoggerChannelSamples(host, board, np.asarray(c.values)[i])
    return out


def _station_scenario(scenario: Scenario, layout: str, duration_s: float | None) -> Scenario:
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; expected one of {LAYOUTS}")
    # The corpus keeps the endoscope video (record_demo reads it): render always.
    overrides = {"rig.logger_generation": layout, "station.camera.render": "always"}
    if duration_s is not None:
        overrides["duration_s"] = float(duration_s)
    s = scenario.with_overrides(overrides)
    if layout == "exvivo" and not s.station.camera.enabled:
        raise ValueError("the ex-vivo layout cuts episodes by their endoscope clip: "
                         "station.camera.enabled must be true")
    return s


def record_demo(scenario: Scenario, seed: int, layout: str, duration_s: float | None = None,
                progress: Callable[[float], None] | None = None) -> DemoRecording:
    """Simulates one scripted demonstration with the logger generation of `layout`; nothing is written."""
    from pydrake.systems.analysis import Simulator

    from lapdrake.builder import build_diagram
    from lapdrake.episode_runner import run_chunks
    from lapdrake.simulation import quiet_garbage_collector
    from lapdrake.systems.sim.stage_monitor import STAGES

    scenario = _station_scenario(scenario, layout, duration_s)
    duration_s = scenario.duration_s
    params = load_logger_params(generation=layout)
    # Half a camera period: every frame is gathered once, and well under the loggers' ~2 s buffers.
    step_s = 0.5 / scenario.station.camera.rate_hz
    built = build_diagram(scenario, seed=seed, collect_demonstration_s=step_s)
    _check_layout_facts(built, params, layout)
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    violation = STAGES.index(_TROCAR_VIOLATION)
    simulator.Initialize()
    wall0 = time.perf_counter()

    def on_chunk(t, _wall_s):
        if progress is not None:
            progress(t)
        if built.output(context, "stages")[violation] > 0.5:
            return "trocar violation"
        return None

    with quiet_garbage_collector():
        # Drake stopping the plant ends the run as "simulator error: …": the demonstration is not kept.
        ended_by = run_chunks(simulator, duration_s, chunk_s=step_s, on_chunk=on_chunk,
                              catch_interrupt=False).ended_by
    wall = time.perf_counter() - wall0
    streams = built.output(context, "demonstration")  # gathered by the diagram, up to its last instant
    return _demo_recording(built, scenario, params, seed, layout, streams, ended_by,
                           sim_s=float(context.get_time()), wall_s=wall)


def _demo_recording(built, scenario: Scenario, params: LoggerParams, seed: int, layout: str, streams,
                    ended_by: str, sim_s: float, wall_s: float) -> DemoRecording:
    """The DemoRecording of a run of `built` that ended at `sim_s`, from its collected `streams`
    (a DemonstrationStreams): what the layout's logger keeps, the frames, the pedal, the labels."""
    loggers = {arm: {ch: _sent_values(c) for ch, c in streams.logger[arm].items()} for arm in ARMS}
    if layout == "exvivo":
        loggers = {arm: shared_log_rows(channels) for arm, channels in loggers.items()}
    fps = float(scenario.station.camera.rate_hz)
    episode = Episode(
        name=f"seed_{seed}", generation=layout, loggers=loggers,
        frame_times_s=streams.frame_times_s,
        pedal_times_s=streams.pedal_times_s, pedal_pressed=streams.pedal_pressed,
        # The labels end with the recording: a plan that runs past a short episode ends there.
        phase_boundaries_s=np.minimum(np.asarray(built.surgeon_plan.phase_boundaries_s, float), sim_s),
        metadata={
            "shaft_length_m": {arm: float(built.station.arms[arm].geometry.board_to_tip_m) for arm in ARMS},
            "imu_mount_roll_rad": float(params.imu.mount_roll_rad),
            "board_ids": {arm: board_id(arm) for arm in ARMS},
            "side_source": "simulation",
            "fps": fps,
            "seed": int(seed),
            "source": "lapdrake demos",
        })
    return DemoRecording(episode=episode, frames=list(streams.frames), fps=fps,
                         truth_time_s=streams.truth_time_s, truth_state=dict(streams.truth_state),
                         ended_by=ended_by, sim_s=sim_s, wall_s=wall_s, logger_params=params)


def _check_layout_facts(built, params: LoggerParams, layout: str) -> None:
    """Warns where the simulated logger disagrees with what the layout can record."""
    for arm in ARMS:
        ell = built.station.arms[arm].geometry.board_to_tip_m
        if abs(ell - params.shaft_length_m) > 1e-4:
            warnings.warn(f"{arm}: the instrument's board_to_tip_m = {ell} m differs from the logger "
                          f"model's shaft_length_m = {params.shaft_length_m} m; ToF depth will read "
                          f"{(params.shaft_length_m - ell) * 1e3:+.1f} mm off", stacklevel=3)
    if abs(params.imu.mount_roll_rad - READER_MOUNT_ROLL_RAD[layout]) > 1e-6:
        warnings.warn(f"the {layout} logger model mounts the IMU at roll {params.imu.mount_roll_rad} rad but the "
                      f"{layout} reader assumes {READER_MOUNT_ROLL_RAD[layout]} rad", stacklevel=3)


def _shift(episode: Episode, offset_s: float) -> Episode:
    """The episode later on the host clock by offset_s (board clocks keep their time since boot)."""
    loggers = {arm: {ch: LoggerChannelSamples(c.host_time_s + offset_s, c.board_time_s, c.values)
                     for ch, c in channels.items()}
               for arm, channels in episode.loggers.items()}
    b = episode.phase_boundaries_s
    return dataclasses.replace(
        episode, loggers=loggers, frame_times_s=episode.frame_times_s + offset_s,
        pedal_times_s=episode.pedal_times_s + offset_s, phase_boundaries_s=None if b is None else b + offset_s)


class DemoFailures(RuntimeError):
    """Some demonstrations raised; the others are written (each message names its seed)."""


@dataclasses.dataclass
class DemoOutcome:
    """What one demonstration task reports back to the driver (small: no samples, no frames).

    written: the episode folder (in vivo) or None (ex vivo: its files are written but the corpus's labels
    line, which marks it complete, is the driver's to write, from `labels_record`).
    recording: the DemoRecording (frames dropped), only when the caller asked to keep it.
    """

    seed: int
    name: str
    ended_by: str
    sim_s: float
    wall_s: float
    frames: int
    written: Path | None = None
    labels_record: dict | None = None
    recording: DemoRecording | None = None
    profile: dict | None = None   # SystemProfiler report of the simulation, when asked for


def demo_task(scenario: Scenario, out_dir: Path, layout: str, seed: int, duration_s: float,
              keep_recording: bool = False, progress: Callable[[float], None] | None = None,
              profile: bool = False) -> DemoOutcome:
    """Simulates demonstration `seed` and writes its own files; one task of `generate_demos`.

    Episodes are named by seed (`episode_name`), so tasks never write the same file. In vivo an episode
    is one folder, written whole here. Ex vivo the episodes of a corpus share one labels file, so this
    writes the episode's logger and clip files and returns its labels record; the driver adds the line.
    """
    out_dir = Path(out_dir)
    name = episode_name(layout, seed, duration_s)
    from lapdrake.profiling import run_profiled
    rec, report = run_profiled(lambda: record_demo(scenario, seed, layout, duration_s, progress=progress),
                               lambda r: r.wall_s, profile)
    outcome = DemoOutcome(seed=seed, name=name, ended_by=rec.ended_by, sim_s=rec.sim_s, wall_s=rec.wall_s,
                          frames=len(rec.episode.frame_times_s), profile=report)
    if rec.ended_by != "duration":
        return outcome
    offset = episode_start_s(layout, seed, duration_s)  # simulation time starts at 0
    rec.episode = dataclasses.replace(_shift(rec.episode, offset), name=name)
    rec.truth_time_s = rec.truth_time_s + offset
    if layout == "invivo":
        outcome.written = invivo.write_invivo_episode(
            out_dir / INVIVO_BATCH / name, rec.episode, video_frames=rec.frames or None, fps=rec.fps,
            link_delay_s=rec.logger_params.link.min_delay_s)
    else:
        _, outcome.labels_record = exvivo.write_exvivo_episode_files(out_dir, rec.episode, video_frames=rec.frames)
    rec.frames = []  # written; do not keep a whole corpus's video in memory
    if keep_recording:
        outcome.recording = rec
    return outcome


def _refuse_other_layout(out_dir: Path, layout: str) -> None:
    """Appending one layout to a corpus of the other would hide it: a folder with MCU/ reads as one
    ex-vivo corpus, and its in-vivo episodes would no longer be found (FileExistsError)."""
    from lapdrake.corpus.discover import episode_sources
    from lapdrake.corpus.exvivo import is_exvivo_corpus

    if layout == "invivo" and is_exvivo_corpus(out_dir):
        raise FileExistsError(f"{out_dir} holds an ex-vivo corpus: --layout invivo --append would mix the "
                              "layouts; write the in-vivo episodes to another folder")
    if layout == "exvivo" and not is_exvivo_corpus(out_dir) and episode_sources(out_dir):
        raise FileExistsError(f"{out_dir} holds in-vivo episodes: --layout exvivo --append would hide them "
                              "behind an ex-vivo corpus; write it to another folder")


def generate_demos(scenario: Scenario, out_dir, episodes: int, layout: str, first_seed: int,
                   duration_s: float | None = None, progress: bool = True,
                   on_recorded: Callable[[DemoRecording], None] | None = None, append: bool = False,
                   cluster=None, profiles: list | None = None) -> list[Path]:
    """Simulates `episodes` scripted demonstrations (seeds first_seed, first_seed + 1, ...) and writes them.

    Returns what was written, one entry per layout unit: in vivo the episode folders
    (`out_dir/batch_0000/<yyyymmdd_hhmmss>`), ex vivo the corpus folder (`out_dir`). A folder that
    already holds anything is refused (FileExistsError) unless `append`; then a demonstration already on
    disk (same seed and duration, so the same name) is kept and not simulated again, so an interrupted
    run resumes and nothing written earlier is overwritten. `on_recorded(recording)` is
    called with each episode after it is written (on the absolute host clock), e.g. to compare with the
    truth.

    cluster: a lapdrake.tasks.Cluster; one task per episode (`demo_task`) on Ray when it asks
    for more than one worker or names an address, else in this process (the default). The layout is the
    same either way; ex vivo this process alone writes the shared labels file, as each task finishes.

    profiles: a list to which each simulated episode's SystemProfiler report is appended (each task
    profiles itself); None profiles nothing.
    """
    from tqdm import tqdm

    from lapdrake.tasks import Cluster, Resources, TaskFailed, run_tasks

    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; expected one of {LAYOUTS}")
    cluster = cluster or Cluster()
    out_dir = Path(out_dir)
    if not append and out_dir.is_dir() and any(out_dir.iterdir()):
        raise FileExistsError(f"{out_dir} already holds data; pass --append (append=True) to add to it "
                              "(episodes already there are kept)")
    if append and out_dir.is_dir():
        _refuse_other_layout(out_dir, layout)
    out_dir.mkdir(parents=True, exist_ok=True)
    duration = scenario.duration_s if duration_s is None else float(duration_s)
    _station_scenario(scenario, layout, duration)  # refuse a bad scenario before any task starts
    seeds = [first_seed + k for k in range(episodes)]
    written: list[Path] = []
    in_process = cluster.in_process
    unit = "sim s" if in_process else "episode"
    total = duration * episodes if in_process else episodes
    with tqdm(total=total, unit=unit, disable=not progress, file=sys.stderr,
              bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} " + unit + " [{elapsed}<{remaining}]") as bar:
        todo = []
        for seed in seeds:
            name = episode_name(layout, seed, duration)
            if episode_written(out_dir, layout, name):
                bar.update(duration if in_process else 1)
                bar.write(f"seed {seed}: {name} already written; kept")
            else:
                todo.append(seed)

        def advance_from(base):
            def advance(t):
                bar.update(min(base + t, bar.total) - bar.n)  # tqdm redraws at most every 0.1 s
            return advance

        # Absolute: a Ray worker may run in another working directory (or on another node sharing OUT).
        arguments = [(scenario, out_dir.resolve(), layout, seed, duration, on_recorded is not None, None,
                      profiles is not None) for seed in todo]
        task = demo_task
        if in_process:  # the sim-time bar, advanced by the task as it simulates
            def task(*args):
                bar.set_description(f"demo seed {args[3]}")
                base = bar.n
                outcome = demo_task(*args[:6], progress=advance_from(base), profile=args[7])
                bar.update(base + duration - bar.n)
                return outcome
        failures = []
        for i, outcome in run_tasks(task, arguments, cluster, Resources(num_cpus=1)):
            seed = todo[i]
            if not in_process:
                bar.update(1)
            if isinstance(outcome, TaskFailed):
                failures.append(f"seed {seed}: {outcome.message}")
                bar.write(f"seed {seed}: failed: {outcome.message}")
                continue
            if profiles is not None and outcome.profile is not None:
                profiles.append(outcome.profile)
            if outcome.ended_by != "duration":
                bar.write(f"seed {seed}: ended by {outcome.ended_by} at {outcome.sim_s:.2f} s; not written")
                continue
            if layout == "invivo":
                written.append(outcome.written)
            else:
                exvivo.upsert_labels(out_dir, outcome.name, outcome.labels_record)  # the episode is complete
                if out_dir not in written:
                    written.append(out_dir)
            bar.write(f"seed {seed}: {outcome.name} written ({outcome.wall_s:.1f} s wall for "
                      f"{outcome.sim_s:.1f} sim s, {outcome.frames} frames)")
            if on_recorded is not None:
                on_recorded(outcome.recording)
    if failures:
        raise DemoFailures(f"{len(failures)} demonstration(s) failed (the others are written; run again "
                           "with --append to retry): " + "; ".join(failures))
    return sorted(written)
