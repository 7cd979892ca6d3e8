"""Ships a selected checkpoint as the policy `--policy selected` runs: fp16 weights and a card.

    python benchmarks/ship_policy.py CKPT --selection SELECTION_DEPLOYED.json [--gates GATES.json]
        [--out models/policy_selected] [--scenario SCENE.yaml] [--pairs PAIRS] [--windows 8] [--seed 0]
        [--max-mb 50] [--tolerance 0.02]

SELECTION_DEPLOYED.json is what `lapdrake evaluate --selection --policy CKPT` wrote for this very
checkpoint (its sha256 is checked); GATES.json what `lapdrake gates --ckpt CKPT --json` wrote. Writes
OUT/policy.pt (EMA weights in float16, everything else as it was), OUT/card.json and OUT/README.md (the
card: corpus, scene and its randomisation ranges, training steps and time, validation MAE, the four
cells with Wilson 95 % and the blind rows' Fisher p, the gates' verdict, the fp16 check). The folder is
written whole or not at all, after the fp16 file loaded back and its actions on observation windows of
the checkpoint's held-out pairs (or --pairs) matched the fp32 checkpoint's within --tolerance, and it
is at most --max-mb. lapdrake.evaluation.ship says what is kept and why. benchmarks/e2e_policy.sh makes
CKPT, the selection and the gates in one command; docs/selection.md ("Shipping the selected policy").

Exit status: 0 shipped; 2 an input that does not load or fit (one line naming the file and key), or a
refusal: the file exceeds --max-mb, or the fp16 actions are beyond --tolerance (nothing is written).
"""

from __future__ import annotations

import sys
from pathlib import Path

from lapdrake import arguments, resources
from lapdrake.cli import _Parser, _input_errors, _one_line  # lapdrake's own one-line error policy
from lapdrake.evaluation import ship


def main(argv=None) -> int:
    parser = _Parser(prog="ship_policy.py", description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", metavar="CKPT", help="the selected checkpoint (lapdrake train)")
    parser.add_argument("--selection", required=True, metavar="SELECTION_DEPLOYED.json",
                        help="lapdrake evaluate --selection's result for CKPT")
    parser.add_argument("--gates", default=None, metavar="GATES.json", help="lapdrake gates --json's report for CKPT")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="the folder to write (default: the source tree's models/policy_selected)")
    parser.add_argument("--scenario", default=None, metavar="SCENE.yaml",
                        help="the scene the selection ran on (default: the selection's own record of it)")
    parser.add_argument("--pairs", default=None, metavar="DIR",
                        help="pairs for the fp16 check's windows (default: the checkpoint's own validation pairs)")
    parser.add_argument("--windows", type=arguments.positive_int, default=ship.DEFAULT_WINDOWS,
                        help=f"observation windows of the fp16 check (default {ship.DEFAULT_WINDOWS})")
    parser.add_argument("--seed", type=arguments.non_negative_int, default=0, help="DDIM seed of the check")
    parser.add_argument("--max-mb", type=arguments.positive, default=ship.MAX_SHIPPED_MB,
                        help=f"refuse a file larger than this (default {ship.MAX_SHIPPED_MB:g} MB)")
    parser.add_argument("--tolerance", type=arguments.positive, default=ship.DEFAULT_TOLERANCE,
                        help="refuse when the fp16 actions differ by more (normalised units, default "
                             f"{ship.DEFAULT_TOLERANCE:g}: 1 %% of each channel's range)")
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:
        return e.code if isinstance(e.code, int) else 0
    out = Path(args.out) if args.out else resources.selected_policy_dir()  # where --policy selected looks
    try:
        result = ship.ship_policy(args.checkpoint, args.selection, out, gates_path=args.gates,
                                  scenario=args.scenario, pairs=args.pairs, windows=args.windows, seed=args.seed,
                                  max_mb=args.max_mb, tolerance=args.tolerance)
    except _input_errors() + (OSError,) as e:  # OSError: an unwritable --out too
        print(f"ship_policy.py: {_one_line(e)}", file=sys.stderr)
        return 2
    card = result.card
    check = card["fp16_check"]
    print(f"shipped {result.checkpoint} ({card['files']['size_mb']:.2f} MB, from {card['files']['source_size_mb']:.2f} MB)")
    print(f"fp16 check: {check['windows']}, max |Δ| {check['max_normalised']:.2e} normalised "
          f"(tolerance {check['tolerance']:g})")
    print(f"card: {result.out_dir / ship.CARD_MD}, {result.out_dir / ship.CARD_JSON}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
