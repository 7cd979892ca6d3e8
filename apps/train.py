"""`lapdrake train`: train the diffusion policy on exported episodes (a thin layer over train_policy).

    lapdrake train --data DIR --config diagrams/policy_default.yaml --out ckpt.pt [--steps N] [--resume]

Writes the checkpoint (config, normaliser, raw + EMA weights, optimiser, RNG states) and a loss-curve PNG
beside it (`ckpt.loss.png`); reports the validation action MAE on the last 5 % of episodes.
"""

from __future__ import annotations

import argparse

from lapdrake import arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="folder of exported episode .npz files")
    parser.add_argument("--config", default=None, help="policy config YAML (default: built-in defaults)")
    parser.add_argument("--out", required=True, help="checkpoint path, e.g. ckpt.pt")
    parser.add_argument("--steps", type=arguments.positive_int, default=None, help="total optimiser steps (overrides config)")
    parser.add_argument("--resume", action="store_true", help="continue from --out if it exists")
    parser.add_argument("--device", default=None, help="torch device (default: cuda if present, else cpu)")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")


def run(args: argparse.Namespace) -> int:
    from lapdrake.learning.config import load_config
    from lapdrake.learning.train import train_policy

    config = load_config(args.config) if args.config else None
    try:
        train_policy(args.data, config, args.out, steps=args.steps, resume=args.resume,
                     progress=not args.no_progress, device=args.device)
    except KeyboardInterrupt:
        return 130
    return 0
