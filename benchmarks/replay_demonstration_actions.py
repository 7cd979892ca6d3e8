"""A demonstration's own action chunks replayed through the ChunkExecutor on its own scene: the labels and
their execution without the network (issue 21's systematic cut miss).

    python benchmarks/replay_demonstration_actions.py --pairs PAIRS/batch_0000 --first-seed 100 --episodes 4 \
        [--scenario diagrams/sim_wide.yaml] [--anchor-pose observation] [--timing anchor] [--lead-s 0] \
        [--duration 15] --out OUT.json

The demonstrations of `lapdrake demos --first-seed S` are named by seed (lapdrake.demos.episode_name), so
demonstration S + k was recorded on the scene seed S + k draws, and its exported pairs (`lapdrake replay
--export`) hold, per endoscope frame k (camera time t_k from the episode start), the 16-step chunk
labelled from that frame. Here the episode of the same seed runs with an external driver in the
policy's place: every action period it publishes the chunk of the newest frame with t_k ≤ t, anchored at
t_k, into the same ChunkExecutor, RCM IK and governor a policy drives (instant loop: no inference, no arm
response). Unbinned, unlike the `open_loop_replay` blind row, which averages many demonstrations per
phase bin. If this reaches the cut site where the demonstration did, the labels and their execution are
sound and a policy's miss is the network's.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

import numpy as np


def _replay_driver(pairs_npz: Path, control_params):
    """build_diagram's external driver: the pairs' chunks by time → a ChunkExecutor → both arms."""
    from pydrake.common.value import AbstractValue
    from pydrake.systems.framework import LeafSystem

    from lapdrake.chunks import ActionChunk
    from lapdrake.contract import ARMS
    from lapdrake.systems.control.chunk_executor import ChunkExecutor, tip_pose_port

    with np.load(pairs_npz, allow_pickle=False) as data:
        times, chunks, valid = np.asarray(data["t"], float), np.asarray(data["actions"], float), data["valid"]

    class EpisodeActionReplay(LeafSystem):
        """Publishes, every action period, the chunk of the newest frame at or before now (stateless in
        Python: the chunk lives in the Context)."""

        def __init__(self, period_s: float):
            super().__init__()
            self._chunk = self.DeclareAbstractState(AbstractValue.Make(ActionChunk()))
            self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._step)
            self.DeclareAbstractOutputPort(
                "action_chunk", lambda: AbstractValue.Make(ActionChunk()),
                lambda c, o: o.set_value(c.get_abstract_state(self._chunk).get_value()),
                prerequisites_of_calc={self.abstract_state_ticket(self._chunk)})

        def _step(self, context, state):
            k = int(np.searchsorted(times, context.get_time() + 1e-9, side="right")) - 1
            chunk = ActionChunk() if k < 0 else ActionChunk(anchor_time_s=float(times[k]), actions=chunks[k],
                                                            valid=bool(valid[k]))
            state.get_mutable_abstract_state(self._chunk).set_value(chunk)

    def driver(builder, ports, control):
        replay = builder.AddNamedSystem("demonstration_action_replay", EpisodeActionReplay(control_params.action_period_s))
        trocars = {arm: builder.GetSubsystemByName(f"{arm}_rcm_ik").kinematics.p_WT for arm in ARMS}
        executor = builder.AddNamedSystem("chunk_executor", ChunkExecutor(control_params, trocars))
        builder.Connect(replay.GetOutputPort("action_chunk"), executor.GetInputPort("action_chunk"))
        for arm in ARMS:
            ik = builder.GetSubsystemByName(f"{arm}_rcm_ik")
            builder.Connect(ik.GetOutputPort("tip_pose"), executor.GetInputPort(tip_pose_port(arm)))
            builder.Connect(executor.GetOutputPort(f"{arm}_trocar_target"), control["trocar_targets"][arm])
            builder.Connect(executor.GetOutputPort(f"{arm}_jaw_command"), control["jaw_inputs"][arm])
        builder.Connect(executor.GetOutputPort("energy_request"), control["energy_request_input"])
        return executor.GetOutputPort("energy_request")

    return driver


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=Path, required=True, help="folder of the demonstrations' pairs (*.npz)")
    parser.add_argument("--first-seed", type=int, required=True, help="the seed of the first demonstration")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--scenario", default="diagrams/sim_wide.yaml")
    parser.add_argument("--anchor-pose", choices=("observation", "adoption"), default="observation")
    parser.add_argument("--timing", choices=("anchor", "adoption"), default="anchor")
    parser.add_argument("--lead-s", type=float, default=0.0, help="anchor timing: how early tip steps are sent")
    parser.add_argument("--j0", type=int, default=None, help="adoption timing: j0 of the tip and roll groups "
                        "(default: the scenario's)")
    parser.add_argument("--duration", type=float, default=15.0)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    if args.episodes < 1 or not args.duration > 0 or not 0.0 <= args.lead_s <= 1.0:
        print("--episodes must be ≥ 1, --duration > 0 and --lead-s in [0, 1] s", file=sys.stderr)
        return 2
    if not args.out.parent.is_dir():
        print(f"--out {args.out}: no such folder {args.out.parent}", file=sys.stderr)
        return 2
    try:
        return _run(args, argv)
    except (ValueError, OSError) as e:  # a bad scenario, an executor setting out of range, an unwritable --out
        print(f"{type(e).__name__}: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2


def _run(args, argv) -> int:
    from lapdrake.builder import build_diagram
    from lapdrake.demos import episode_name
    from lapdrake.scenario import load_scenario
    from lapdrake.simulation import simulate_built

    scenario = load_scenario(args.scenario)
    files = []
    for k in range(args.episodes):
        seed = args.first_seed + k
        path = args.pairs / f"{episode_name('invivo', seed, scenario.duration_s)}.npz"
        if not path.exists():
            print(f"no pairs for seed {seed}: {path}", file=sys.stderr)
            return 2
        files.append((seed, path))
    params = copy.deepcopy(scenario.control.executor)
    params.anchor_pose, params.timing = args.anchor_pose, args.timing
    params.arm_delay_s, params.lead_lag = args.lead_s, False
    if args.j0 is not None:
        params.j0_tip = params.j0_roll = args.j0
    episodes = []
    for seed, path in files:
        s = copy.deepcopy(scenario)
        s.control.driver = "external"
        built = build_diagram(s, seed=seed, driver=_replay_driver(path, params))
        t0 = time.perf_counter()
        episode = simulate_built(built, seed, args.duration)
        episode["pairs"] = str(path)
        episodes.append(episode)
        a = episode["cut_site_approach"]
        print(f"seed {seed}: {[k for k, v in episode['stages'].items() if v]} closest {a['closest_mm']} mm "
              f"bite {a['at_bite_mm']} mm; {time.perf_counter() - t0:.0f} s", flush=True)
    result = {"note": f"{Path(__file__).name} {' '.join(argv if argv is not None else sys.argv[1:])}",
              "executor": {"anchor_pose": params.anchor_pose, "timing": params.timing, "lead_s": args.lead_s,
                           "j0_tip": params.j0_tip, "j0_roll": params.j0_roll, "n_exec": params.n_exec},
              "episodes": episodes}
    args.out.write_text(json.dumps(result, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
