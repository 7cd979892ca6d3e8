"""`lapdrake export --format lerobot PAIRS --out DATASET`: training pairs as a LeRobotDataset v3.0.

PAIRS is the folder `lapdrake replay --export` wrote (one .npz per episode, read with the episodes' video).
DATASET becomes a LeRobot v3.0 dataset root (meta/, data/, videos/; lapdrake.lerobot_export),
which LeRobot loads with `LeRobotDataset(repo_id, root=DATASET)`. Each channel's identified latency and
the shift compensation applied are kept in `meta/info.json` under "lapdrake" and per episode in the
episodes table. Needs pyarrow (`pip install 'lapdrake[lerobot]'`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

FORMATS = ("lerobot",)


def _image_size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 320x192, not {text!r}") from None
    if width <= 0 or height <= 0 or width % 2 or height % 2:
        raise argparse.ArgumentTypeError(f"{text}: width and height must be positive and even (yuv420p)")
    return width, height


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("pairs", type=Path, metavar="PAIRS", help="folder of training-pair .npz files (lapdrake replay --export)")
    parser.add_argument("--format", choices=FORMATS, required=True, help="dataset format to write")
    parser.add_argument("--out", type=Path, required=True, metavar="DATASET", help="the dataset root to write")
    parser.add_argument("--task", default=None, help="the episodes' task description (LeRobot's tasks table)")
    parser.add_argument("--image-size", type=_image_size, default=None, metavar="WxH",
                        help="stored video size (default: the contract's 320x192)")
    parser.add_argument("--latency", type=Path, default=None, metavar="TABLE.yaml",
                        help="only for npz files written before they recorded their compensation: the table they were made with")
    parser.add_argument("--invert-lag", action="store_true", help="with --latency: the lags were inverted")
    parser.add_argument("--overwrite", action="store_true", help="replace DATASET if it is not empty")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from lapdrake.contract import IMAGE_HEIGHT, IMAGE_WIDTH
    from lapdrake.lerobot_export import DEFAULT_TASK, export_lerobot
    from lapdrake.latency import load_latency_table

    if not args.pairs.exists():
        raise FileNotFoundError(f"no such folder {args.pairs}")
    table = load_latency_table(args.latency) if args.latency else None
    try:
        result = export_lerobot(args.pairs, args.out, task=args.task or DEFAULT_TASK,
                                image_size=args.image_size or (IMAGE_WIDTH, IMAGE_HEIGHT), latency_table=table,
                                invert_lag=args.invert_lag, overwrite=args.overwrite, progress=not args.no_progress)
    except ModuleNotFoundError as e:
        if e.name != "pyarrow":
            raise
        print(f"lapdrake export: {e}", file=sys.stderr)
        return 2
    for name, reason in result.skipped:
        print(f"skipped {name}: {reason}")
    print(f"wrote LeRobot v3.0 dataset {result.root}: {result.episodes} episodes, {result.frames} frames at "
          f"{result.fps} fps")
    return 0
