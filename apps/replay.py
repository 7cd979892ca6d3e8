"""`lapdrake replay PATH`: recorded episodes through the latency compensator, to training pairs or Meshcat.

PATH is an in-vivo episode folder, an ex-vivo session folder, a lapdrake MCAP recording (`lapdrake simulate
--record`, or a hardware session: the raw logger streams as received, lapdrake.corpus.mcap_episode), or a
directory of any of these. Each episode is read, checked by the quality filters (docs/design.md §9) and, with
`--export OUT`, written as OUT/<episode>.npz (lapdrake.corpus.export). With `--policy CKPT` each episode
also runs through the whole control stack on the ReplayStation (lapdrake.replay, built by
lapdrake.builder.build_diagram), the policy open loop on the recorded, compensated observations, and its
actions are exported beside the recorded ones (`policy_actions`). With `--meshcat` each episode plays
through the same diagram and both instruments' reconstructed shafts are drawn through their trocars.
Bad episodes are reported with the reason and skipped; the batch goes on (lapdrake.replay.replay_batch).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lapdrake import arguments
from lapdrake.corpus.discover import episode_sources
from lapdrake.corpus.episode import ReadOptions
from lapdrake.latency import load_latency_table
from lapdrake.replay import replay_batch, replay_in_meshcat  # noqa: F401 (replay_in_meshcat: the app's API)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", type=Path, help="episode folder, ex-vivo session folder, .mcap recording, or a directory of them")
    parser.add_argument("--latency", type=Path, default=None,
                        help="latency table YAML (default: diagrams/latency_<generation>.yaml values)")
    parser.add_argument("--export", type=Path, default=None, metavar="OUT",
                        help="write OUT/<episode>.npz training pairs")
    parser.add_argument("--policy", type=lambda text: Path(arguments.policy_checkpoint(text)), default=None,
                        metavar="CKPT.pt",
                        help="run the policy open loop on each episode; with --export, its actions beside the recorded ones")
    parser.add_argument("--meshcat", action="store_true", help="play each episode in Meshcat")
    parser.add_argument("--meshcat-open", action="store_true",
                        help="let Meshcat listen on all network interfaces (default: localhost only)")
    parser.add_argument("--invert-lag", action="store_true",
                        help="undo first-order channel lags before shifting (beyond the paper)")
    parser.add_argument("--realtime", type=arguments.positive, default=1.0, help="Meshcat playback rate")
    parser.add_argument("--no-video", action="store_true", help="do not decode the endoscope video")
    ReadOptions.add_arguments(parser)


def run(args) -> int:
    """Exit 0 when at least one episode replayed, 1 when none did (none found, or every one skipped), 2
    (lapdrake.cli) when PATH is not a folder or a recording or the latency table is bad."""
    if args.policy is not None:
        if args.export is None and not args.meshcat:
            print("lapdrake replay: --policy runs with --export OUT or --meshcat (alone it would produce "
                  "nothing)", file=sys.stderr)
            return 2
        from lapdrake.learning.policy import load_checkpoint
        load_checkpoint(args.policy)  # a bad file exits 2 now (lapdrake.cli), not once per episode
    from lapdrake.corpus.checks import refuse_overlap
    refuse_overlap("--export", args.export, [args.path])  # the pairs never go into (or over) the corpus
    table = load_latency_table(args.latency) if args.latency else None  # a LatencyTableError exits 2
    sources = episode_sources(args.path, ReadOptions.from_arguments(args))  # a CorpusError (not a corpus) exits 2
    if not sources:
        print(f"lapdrake replay: no episodes under {args.path}", file=sys.stderr)
        return 1
    meshcat = None
    if args.meshcat:
        from lapdrake.meshcat_server import start_meshcat
        meshcat = start_meshcat(open_to_network=args.meshcat_open)
    report = replay_batch(sources, table=table, export=args.export, policy=args.policy, meshcat=meshcat,
                          invert_lag=args.invert_lag, realtime_rate=args.realtime, video=not args.no_video)
    for name, reason in report.skipped:
        print(f"skipped {name}: {reason}")
    for name, repairs in report.repaired:
        print(f"repaired {name}: {'; '.join(repairs)}")
    for path in report.removed:
        print(f"removed stale {path} (its episode was not exported this time)")
    print(f"replayed {report.done} of {report.total} episodes in {report.seconds:.2f} s"
          + (f", exported to {args.export}" if args.export is not None else ""))
    return 0 if report.done else 1
