"""`lapdrake corpus check DIR`: an inventory of a corpus before training.

    lapdrake corpus check DIR [--csv inventory.csv] [--json inventory.json] [--plot inventory.png]

Reads every episode under DIR (released in-vivo or ex-vivo layout, or lapdrake MCAP recordings) and
prints, per episode, duration, IMU rate, packet loss, where the sides came from, the clock check and the
quality filter's verdict with its reasons; then the totals. See lapdrake.corpus.inventory. Exit 0 when
the folder could be listed (whatever the verdicts), 1 when it holds no episode or a report cannot be
written, 2 when DIR is neither a folder nor a recording (lapdrake.cli's exit-status policy).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="corpus_command", required=True)
    check = sub.add_parser("check", help="inventory and quality verdicts of every episode under DIR")
    check.add_argument("path", metavar="DIR", help="a corpus folder, an episode folder or an .mcap recording")
    check.add_argument("--csv", default=None, help="also write one row per episode as CSV")
    check.add_argument("--json", default=None, help="also write episodes and totals as JSON")
    check.add_argument("--plot", default=None, help="also draw duration, IMU rate and packet loss per episode (PNG)")
    check.add_argument("--no-progress", action="store_true", help="no progress bar")
    from lapdrake.corpus.episode import ReadOptions
    ReadOptions.add_arguments(check)


def run(args: argparse.Namespace) -> int:
    from lapdrake.corpus.inventory import inventory, plot, table, write_reports

    if args.plot and Path(args.plot).suffix.lower() not in (".png", ".svg", ".pdf"):
        print(f"lapdrake corpus check: --plot {args.plot}: expected a .png, .svg or .pdf file", file=sys.stderr)
        return 2
    from lapdrake.corpus.episode import ReadOptions
    from lapdrake.corpus.checks import refuse_overlap
    for argument in ("csv", "json", "plot"):  # a report written over one of the corpus's own files would destroy it
        out = getattr(args, argument)
        if out and (Path(out).exists() or Path(out).resolve() == Path(args.path).resolve()):
            refuse_overlap(f"--{argument}", out, [args.path])
    rows = inventory(args.path, progress=not args.no_progress, options=ReadOptions.from_arguments(args))  # a CorpusError (not a corpus) exits 2
    if not rows:
        print(f"lapdrake corpus check: no episode found under {args.path}", file=sys.stderr)
        return 1
    print(table(rows))
    try:
        write_reports(rows, args.csv, args.json)
        if args.plot:
            plot(rows, args.plot)
    except OSError as e:
        print(f"lapdrake corpus check: cannot write the report: {e}", file=sys.stderr)
        return 1
    return 0
