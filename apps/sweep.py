"""`lapdrake sweep`: a study of configurations, each trained (or reused) and evaluated, as the paper's Table 2.

    lapdrake sweep STUDY.yaml --out DIR [--workers N] [--ray-address ADDR]
    lapdrake sweep STUDY.yaml --plan [--out DIR]

--plan runs nothing: it lists the cells, the trainings they share, the simulator-domain TCNs and the
episodes (what DIR already holds left out), the study's inputs missing on this machine, and the wall
time projected on 1 to 256 one-CPU workers from per-task costs (lapdrake.evaluation.study_plan).

Each training cell and each evaluation episode is a Ray task (a local Ray by default, a cluster given its
address; --workers 1 runs in this process). Run again with the same study to resume: a finished cell is
never recomputed. Writes DIR/table.md, DIR/table.csv and DIR/table.tex. See lapdrake.evaluation.sweep.
"""

from __future__ import annotations

import sys


def add_arguments(parser):
    parser.add_argument("study", metavar="STUDY.yaml", help="study file (top-level key `study`)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="output folder (resumed if it holds this study); required unless --plan")
    parser.add_argument("--plan", action="store_true",
                        help="list what the study would run and project its wall time; run nothing")
    parser.add_argument("--workers", type=int, default=None,
                        help="parallel tasks (local Ray with N CPUs; default 1: in this process)")
    parser.add_argument("--ray-address", default=None, metavar="HOST:PORT", help="a running Ray cluster")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _fail(message: str) -> int:
    print(f"lapdrake sweep: {message}", file=sys.stderr)
    return 2


def run(args) -> int:
    from lapdrake.tasks import Cluster
    from lapdrake.evaluation.evaluate import EvaluationError
    from lapdrake.evaluation.sweep import SweepError, load_study, stats_line, sweep

    if args.plan:
        from lapdrake.evaluation.study_plan import format_plan, plan_study
        try:
            print(format_plan(plan_study(load_study(args.study), args.out)))
        except SweepError as e:
            return _fail(str(e))
        return 0
    if not args.out:
        return _fail("--out DIR is required (unless --plan)")
    cluster = Cluster.from_arguments(args.workers, args.ray_address)  # a ValueError exits 2 (lapdrake.cli)
    try:
        study = load_study(args.study)
        result = sweep(study, args.out, cluster, progress=not args.no_progress)
    except (SweepError, EvaluationError) as e:
        return _fail(str(e))
    except ConnectionError as e:
        return _fail(f"--ray-address {args.ray_address}: {e}".splitlines()[0])
    for row in result.rows:
        print(f"{row['label']}: {stats_line(row)}")
    print(f"{len(result.ran)} cell(s) run, {len(result.kept)} kept, in {result.wall_s:.1f} s wall")
    for ext, path in result.tables.items():
        print(f"{ext}: {path}")
    for label, message in result.failed.items():
        print(f"cell {label!r} failed: {message}", file=sys.stderr)
    return 1 if result.failed else 0
