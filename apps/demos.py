"""`lapdrake demos`: a synthetic demonstration corpus from the scripted surgeon, in a released layout.

Each episode runs the simulated diagram with the logger generation of the layout and is written through
the corpus writers (in vivo: OUT/batch_0000/<yyyymmdd_hhmmss>/ per episode; ex vivo: OUT/ is one corpus
folder with MCU/, Blackmagic/ and labels/), so
`lapdrake replay OUT` and training read it exactly as a released corpus. See lapdrake.demos.
"""

from __future__ import annotations

import sys
import time

from lapdrake import arguments
from lapdrake.scenario import ScenarioError, load_scenario


def add_arguments(parser):
    parser.add_argument("--episodes", type=arguments.positive_int, default=1, help="number of episodes (seeds SEED, SEED+1, ...)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--layout", required=True, choices=("exvivo", "invivo"),
                        help="released corpus layout, and the logger generation simulated")
    parser.add_argument("--seed", type=arguments.non_negative_int, default=None, help="first episode seed (default: scenario seed)")
    parser.add_argument("--duration", type=arguments.duration_s, default=None, help="seconds per episode (default: scenario, 15)")
    parser.add_argument("--scenario", default=None, help="scenario YAML (default: diagrams/sim.yaml)")
    parser.add_argument("--append", action="store_true",
                        help="add to a folder that already holds a corpus (episodes already there are kept, "
                             "so an interrupted run resumes)")
    parser.add_argument("--workers", type=int, default=None,
                        help="parallel episodes, one Ray task each (local Ray with N CPUs; default 1: in this "
                             "process)")
    parser.add_argument("--ray-address", default=None, metavar="HOST:PORT",
                        help="a running Ray cluster (every node must see OUT at the same path)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--profile", action="store_true",
                        help="profile each simulated demonstration and print the merged profile")
    parser.add_argument("--profile-json", default=None, metavar="PROFILE.json",
                        help="also write the merged profile as JSON (implies --profile)")


def run(args) -> int:
    from lapdrake.demos import DemoFailures, generate_demos
    from lapdrake.tasks import Cluster

    cluster = Cluster.from_arguments(args.workers, args.ray_address)  # a ValueError exits 2 (lapdrake.cli)
    scenario = load_scenario(args.scenario)  # a ScenarioError exits 2 naming the key (lapdrake.cli)
    first = scenario.seed if args.seed is None else args.seed
    start = time.perf_counter()
    profiles = [] if args.profile or args.profile_json else None
    try:
        written = generate_demos(scenario, args.out, args.episodes, args.layout, first,
                                 duration_s=args.duration, progress=not args.no_progress, append=args.append,
                                 cluster=cluster, profiles=profiles)
    except DemoFailures as e:
        print(f"lapdrake demos: {e}", file=sys.stderr)
        return 1
    except (ScenarioError, ValueError, OSError) as e:
        print(f"lapdrake demos: {e}", file=sys.stderr)
        return 2
    elapsed = time.perf_counter() - start
    for path in written:
        print(path)
    if profiles:
        from lapdrake.profiling import SystemProfiler
        merged = SystemProfiler.merged(profiles)
        print(f"profile of the {len(profiles)} demonstration(s) simulated (shares of their simulation wall time):")
        print(merged.table())
        if args.profile_json:
            plot = merged.write_json(args.profile_json)
            print(f"profile: {args.profile_json}" + (f"; wall-time timeline: {plot}" if plot else ""))
    print(f"wrote {len(written)} {'corpus' if args.layout == 'exvivo' else 'episode'} folder(s) "
          f"in {elapsed:.1f} s")
    return 0 if written or args.append else 1
