"""`lapdrake replay PATH`: recorded episodes through the latency compensator, to training pairs or Meshcat.

PATH is an in-vivo episode folder, an ex-vivo session folder, a lapdrake MCAP recording (`lapdrake simulate
--record`, or a hardware session: the raw logger streams as received, lapdrake.corpus.mcap_episode), or a
directory of any of these. Each episode is read, checked by the quality filters (DESIGN §9) and, with
`--export OUT`, written as OUT/<episode>.npz (lapdrake.corpus.export). With `--policy CKPT` each episode
also runs through the whole control stack on the ReplayStation (lapdrake.replay, built by
lapdrake.builder.build_diagram), the policy open loop on the recorded, compensated observations, and its
actions are exported beside the recorded ones (`policy_actions`). With `--meshcat` each episode plays
through the same diagram and both instruments' reconstructed shafts are drawn through their trocars.
Bad episodes are reported with the reason and skipped; the batch goes on.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from lapdrake.contract import ARMS
from lapdrake.corpus.align import AlignParams
from lapdrake.corpus.discover import episode_sources
from lapdrake.corpus.episode import CorpusError, Episode
from lapdrake.corpus.export import export_episode, export_path, params_for_episode
from lapdrake.corpus.quality import check_episode
from lapdrake.latency import LatencyTable, LatencyTableError, default_latency_table, load_latency_table

# Where the replayed shafts are drawn: the demonstration trocars are not registered (labels do not need
# them), so each arm gets a nominal one.
DISPLAY_TROCARS_W = {"left": np.array([0.0, -0.06, 0.12]), "right": np.array([0.0, 0.06, 0.12])}
SHAFT_RADIUS_M = 0.0025


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", type=Path, help="episode folder, ex-vivo session folder, .mcap recording, or a directory of them")
    parser.add_argument("--latency", type=Path, default=None,
                        help="latency table YAML (default: diagrams/latency_<generation>.yaml values)")
    parser.add_argument("--export", type=Path, default=None, metavar="OUT",
                        help="write OUT/<episode>.npz training pairs")
    parser.add_argument("--policy", type=Path, default=None, metavar="CKPT.pt",
                        help="run the policy open loop on each episode; with --export, its actions beside the recorded ones")
    parser.add_argument("--meshcat", action="store_true", help="play each episode in Meshcat")
    parser.add_argument("--meshcat-open", action="store_true",
                        help="let Meshcat listen on all network interfaces (default: localhost only)")
    parser.add_argument("--invert-lag", action="store_true",
                        help="undo first-order channel lags before shifting (beyond the paper)")
    parser.add_argument("--realtime", type=float, default=1.0, help="Meshcat playback rate")
    parser.add_argument("--no-video", action="store_true", help="do not decode the endoscope video")


def replay_in_meshcat(episode: Episode, table: LatencyTable, meshcat, align: AlignParams = AlignParams(),
                      realtime_rate: float = 1.0, video: bool = True, policy: Path | None = None) -> int:
    """Plays an episode through the replay diagram (lapdrake.replay) and draws the shafts; returns frames shown."""
    from pydrake.geometry import Cylinder, Rgba, Sphere
    from pydrake.math import RigidTransform

    from lapdrake.geometry import rotation_from_trocar
    from lapdrake.replay import replay_episode, replay_scenario

    scenario = replay_scenario(video=video, policy=policy, invert_lag=align.invert_lag)
    shaft = params_for_episode(episode, align=align).shaft_length_m
    colors = {"left": Rgba(0.2, 0.6, 0.9, 1.0), "right": Rgba(0.9, 0.5, 0.2, 1.0)}
    for i, arm in enumerate(ARMS):
        meshcat.SetObject(f"/replay/{arm}/shaft", Cylinder(SHAFT_RADIUS_M, shaft[i]), colors[arm])
        meshcat.SetObject(f"/replay/{arm}/trocar", Sphere(0.006), Rgba(0.5, 0.5, 0.5, 0.6))
        meshcat.SetTransform(f"/replay/{arm}/trocar", RigidTransform(DISPLAY_TROCARS_W[arm]))
    shown = [0]

    def draw(obs):
        if not obs.valid:
            return
        for i, arm in enumerate(ARMS):
            roll, depression, heading, depth = obs.tip_state[i]
            R_WE = rotation_from_trocar(roll, depression, heading)
            # The shaft spans board (depth − ℓ along s) to tip (depth along s) about the trocar.
            center = DISPLAY_TROCARS_W[arm] + (depth - 0.5 * shaft[i]) * R_WE.col(2)
            meshcat.SetTransform(f"/replay/{arm}/shaft", RigidTransform(R_WE, center))
        shown[0] += 1

    replay_episode(scenario, episode, latency_table=table, realtime_rate=realtime_rate, on_frame=draw)
    return shown[0]


def run(args) -> int:
    try:
        sources = episode_sources(args.path)
    except CorpusError as e:
        print(f"replay: {e}", file=sys.stderr)
        return 1
    if not sources:
        print(f"replay: no episodes under {args.path}", file=sys.stderr)
        return 1
    try:
        table_file = load_latency_table(args.latency) if args.latency else None
    except LatencyTableError as e:
        print(f"replay: {e}", file=sys.stderr)
        return 2
    align = AlignParams(invert_lag=args.invert_lag)
    meshcat = None
    if args.meshcat:
        from lapdrake.meshcat_server import start_meshcat
        meshcat = start_meshcat(open_to_network=args.meshcat_open)
    from tqdm import tqdm

    done, skipped, written = 0, [], set()
    start = time.perf_counter()
    for source in tqdm(sources, desc="replay", unit="episode", file=sys.stderr):
        try:
            episode = source.load()
            report = check_episode(episode)
            if not report.ok:
                skipped.append((source.name, str(report)))
                continue
            table = table_file or default_latency_table(episode.generation)
            params = params_for_episode(episode, align=align)
            if args.export is not None:
                out = export_path(args.export, source.name)
                if args.policy is not None:
                    from lapdrake.replay import export_with_policy, replay_scenario
                    scenario = replay_scenario(video=not args.no_video, policy=args.policy,
                                               invert_lag=args.invert_lag)
                    export_with_policy(episode, scenario, out, table, params)
                else:
                    export_episode(episode, table, out, params)
                written.add(out.resolve())
            if meshcat is not None:
                replay_in_meshcat(episode, table, meshcat, align, args.realtime, video=not args.no_video,
                                  policy=args.policy)
            done += 1
        except Exception as e:  # A bad episode must never end the batch: report it and go on.
            skipped.append((source.name, f"{type(e).__name__}: {e}" if not isinstance(e, CorpusError) else str(e)))
    for name, reason in skipped:
        print(f"skipped {name}: {reason}")
    if args.export is not None:
        for path in remove_stale_exports(args.export, [s.name for s in sources], written):
            print(f"removed stale {path} (its episode was not exported this time)")
    print(f"replayed {done} of {len(sources)} episodes in {time.perf_counter() - start:.2f} s"
          + (f", exported to {args.export}" if args.export is not None else ""))
    return 0 if done else 1


def remove_stale_exports(out_dir, names, written) -> list:
    """Removes the .npz of episodes of this corpus that an earlier export wrote and this one did not (they
    are now skipped); files that belong to no episode of the corpus are left alone. Returns the removed."""
    import pathlib
    removed = []
    for name in names:
        try:
            path = export_path(out_dir, name)
        except CorpusError:
            continue
        if path.exists() and path.resolve() not in written:
            path.unlink()
            removed.append(pathlib.Path(path))
    return removed
