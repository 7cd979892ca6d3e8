"""`lapdrake train-phase`: train the causal TCN phase predictor on frozen-backbone frame features.

    lapdrake train-phase --data DIR --out phase.pt [--config phase.yaml] [--encoder-ckpt ckpt.pt] [--steps N]

With --encoder-ckpt, the policy checkpoint's encoder (and its image size) is the frozen backbone, as in
the paper; otherwise the config's encoder is built (local weights file or random initialisation).
"""

from __future__ import annotations

import argparse

from lapdrake import arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="folder of exported episode .npz files")
    parser.add_argument("--out", required=True, help="phase predictor checkpoint, e.g. phase.pt")
    parser.add_argument("--config", default=None, help="PhaseConfig YAML (default: built-in defaults)")
    parser.add_argument("--encoder-ckpt", type=arguments.policy_checkpoint, default=None,
                        help="policy checkpoint whose encoder to freeze and use (`selected`: the shipped one)")
    parser.add_argument("--steps", type=arguments.positive_int, default=None, help="optimiser steps (overrides config)")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")


def run(args: argparse.Namespace) -> int:
    from lapdrake.learning.config import PhaseConfig, load_config
    from lapdrake.learning.phase_tcn import train_phase

    config = load_config(args.config, PhaseConfig) if args.config else None
    train_phase(args.data, config, args.out, encoder_checkpoint=args.encoder_ckpt, steps=args.steps,
                progress=not args.no_progress)
    return 0
