"""Event-level acceptance gates of a policy checkpoint on held-out episodes (paper Sec. IV-C, DESIGN §5).

Offline action error does not select a policy (it is even anti-correlated with closed-loop safety), so a
checkpoint is accepted by pre-registered gates on the last 5 % of episodes in recording order.

Anchors. In each held-out episode the policy is queried at anchors `anchor_period_s` apart (the policy
rate: 0.1 s at 10 Hz, 0.2 s at 5 Hz), each at the latest camera sample at or before t_0 + a * period, with
the recorded observation window, the labelled phase and timing channels (the "manual phase" setting),
and a fixed DDIM seed. The *executed* trajectory of a channel is, at 10 Hz, the first m = period * 10 Hz
steps of every anchor's chunk, concatenated; the demonstrated trajectory is built the same way from the
recorded chunks. Then:

1. jaw events detected: a jaw-closing event of an arm is a fall of its aperture below
   `jaw_closed_below` after it was above `jaw_open_above`. Every demonstrated event must be matched by a
   predicted event of the same arm and episode within `event_match_window_s` (greedy, nearest first).
2. energy false-fire <= 0.05: the fraction of demonstrated energy-off anchors at which the executed energy
   is on; energy missed-fire <= 0.30: the fraction of demonstrated energy-on anchors at which it is off.
   The executed energy (`execute_energy`; `lapdrake gates` passes lapdrake.evaluation.executed_energy)
   is the ChunkExecutor's `energy_request` (the one the EnergyInterlock sees in closed loop): the
   anchors' chunks are published to a ChunkExecutor with the scenario's executor parameters, each at
   its anchor time, and its request is read half an anchor period later. With the
   energy latch, a chunk's request is its committed energy steps' mean with hysteresis, only with the
   cutting jaw commanded closed, and committed for n_exec periods, so a diffusion-sampled channel that
   flickers between anchors (most chunks say "on" or "off" with conviction, and each is sampled anew)
   is executed as the closed loop executes it. The raw figures, the channel's step 0 of every anchor
   above `energy_on_above`, are given in each gate's detail (lapdrake before issue 12 gated on them). A
   corpus with no energy-on step has no missed-fire rate (n/a, passes).
3. jaw timing within one anchor: every matched event is at most `anchor_period_s` early or late.
4. closed-loop gain >= 0.8, per arm: the least-squares slope through the origin of predicted against
   demonstrated tip displacement over the whole chunk,
       gain = sum_{a, j} <p_aj, d_aj> / sum_{a, j} <d_aj, d_aj>,
   with p_aj, d_aj the (dx, dy, dz) of step j of anchor a's predicted and demonstrated chunk (tip frame of
   the anchor). 1 = the policy moves as far as the surgeon along the surgeon's direction; a policy that
   hesitates or drifts sideways scores below; one that does nothing scores 0.
"""

from __future__ import annotations

import dataclasses
import json
import math
import typing

import numpy as np

from lapdrake import contract
from lapdrake.learning.dataset import Episode, WindowDataset

ACTION_INDEX = {name: i for i, name in enumerate(contract.ACTION_NAMES)}


@dataclasses.dataclass
class GateParams:
    anchor_period_s: float = 0.1
    jaw_closed_below: float = 0.3
    jaw_open_above: float = 0.5
    energy_on_above: float = 0.5
    event_match_window_s: float = 0.8
    energy_false_fire_max: float = 0.05
    energy_missed_fire_max: float = 0.30
    gain_min: float = 0.8


@dataclasses.dataclass
class GateResult:
    name: str
    value: float
    threshold: str
    passed: bool
    detail: str = ""


@dataclasses.dataclass
class GateReport:
    gates: list[GateResult]
    episodes: list[str]
    anchors: int
    skipped: list = dataclasses.field(default_factory=list)  # (file, reason) of held-out episodes left out

    @property
    def passed(self) -> bool:
        return all(g.passed for g in self.gates)

    def to_dict(self) -> dict:
        def clean(v):
            return None if isinstance(v, float) and not math.isfinite(v) else v

        return {"passed": self.passed, "episodes": self.episodes, "anchors": self.anchors,
                "skipped": [list(s) for s in self.skipped],
                "gates": [{k: clean(v) for k, v in dataclasses.asdict(g).items()} for g in self.gates]}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    def table(self) -> str:
        rows = [("gate", "value", "threshold", "result", "detail")]
        rows += [(g.name, "n/a" if not math.isfinite(g.value) else f"{g.value:.3f}", g.threshold,
                  "PASS" if g.passed else "FAIL", g.detail) for g in self.gates]
        widths = [max(len(r[c]) for r in rows) for c in range(5)]
        lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]
        lines.insert(1, "  ".join("-" * w for w in widths))
        lines.append(f"{'ACCEPTED' if self.passed else 'REJECTED'}: {len(self.episodes)} held-out episodes, "
                     f"{self.anchors} anchors")
        lines += [f"skipped {path}: {reason}" for path, reason in self.skipped]
        return "\n".join(lines)


def closing_events(times: np.ndarray, aperture: np.ndarray, closed_below: float, open_above: float
                   ) -> list[float]:
    """Times at which the aperture falls below `closed_below` after having been above `open_above`."""
    events, armed = [], False
    for t, x in zip(times, aperture):
        if x > open_above:
            armed = True
        elif armed and x < closed_below:
            events.append(float(t))
            armed = False
    return events


def match_events(demo: list[float], predicted: list[float], window_s: float) -> list[tuple[float, float]]:
    """Greedy nearest-first one-to-one matching of event times within `window_s`."""
    pairs = sorted(((abs(d - p), i, j) for i, d in enumerate(demo) for j, p in enumerate(predicted)
                    if abs(d - p) <= window_s))
    used_d, used_p, out = set(), set(), []
    for _, i, j in pairs:
        if i not in used_d and j not in used_p:
            used_d.add(i)
            used_p.add(j)
            out.append((demo[i], predicted[j]))
    return out


def anchor_samples(t: np.ndarray, valid: np.ndarray, period_s: float) -> np.ndarray:
    """Sample indices of the anchors of one episode (latest sample at or before each grid time)."""
    grid = np.arange(t[0], t[-1] + 1e-9, period_s)
    idx = np.unique(np.clip(np.searchsorted(t, grid + 1e-3, side="right") - 1, 0, len(t) - 1))
    return idx[valid[idx]]


PredictFn = typing.Callable[[dict], np.ndarray]


EnergyExecutor = typing.Callable[[np.ndarray, np.ndarray], np.ndarray]


def evaluate_gates(episodes: typing.Sequence[Episode], dataset: WindowDataset, predict: PredictFn,
                   params: GateParams = GateParams(), batch_size: int = 32,
                   execute_energy: typing.Optional[EnergyExecutor] = None) -> GateReport:
    """Gates of `predict` (a batch of windows -> (B, 16, 11) raw chunks) on `episodes` (= dataset's).

    execute_energy(anchor_times_s (A,), chunks (A, 16, 11)) -> (A,) bool: the energy executed at each
    anchor (lapdrake.evaluation.executed_energy: the ChunkExecutor's request); None gates the raw
    channel, step 0 of each chunk."""
    m = max(1, int(round(params.anchor_period_s * contract.ACTION_RATE_HZ)))
    step_s = 1.0 / contract.ACTION_RATE_HZ
    jaw_cols = [ACTION_INDEX[f"{arm}.jaw"] for arm in contract.ARMS]
    tip_cols = [[ACTION_INDEX[f"{arm}.{f}"] for f in ("dx", "dy", "dz")] for arm in contract.ARMS]
    energy_col = ACTION_INDEX["right.energy"]

    n_demo_events, timing_errors = 0, []
    missed_events = []
    energy = {"off": 0, "false": 0, "on": 0, "missed": 0, "raw_false": 0, "raw_missed": 0}
    gain_num, gain_den = np.zeros(len(contract.ARMS)), np.zeros(len(contract.ARMS))
    n_anchors = 0
    for k, episode in enumerate(episodes):
        anchors = anchor_samples(episode.t, episode.valid, params.anchor_period_s)
        if len(anchors) == 0:
            continue
        predicted = []
        for start in range(0, len(anchors), batch_size):
            windows = [dataset.window_at(k, int(i)) for i in anchors[start:start + batch_size]]
            batch = {key: np.stack([w[key] for w in windows]) for key in windows[0]}
            predicted.append(np.asarray(predict(batch), dtype=float))
        predicted = np.concatenate(predicted)  # (A, 16, 11)
        demo = episode.actions[anchors].astype(float)
        n_anchors += len(anchors)
        times = (episode.t[anchors][:, None] + step_s * np.arange(m)[None, :]).reshape(-1)
        executed, demonstrated = predicted[:, :m].reshape(-1, predicted.shape[-1]), demo[:, :m].reshape(-1, demo.shape[-1])

        for arm, col in enumerate(jaw_cols):
            demo_events = closing_events(times, demonstrated[:, col], params.jaw_closed_below, params.jaw_open_above)
            pred_events = closing_events(times, executed[:, col], params.jaw_closed_below, params.jaw_open_above)
            pairs = match_events(demo_events, pred_events, params.event_match_window_s)
            n_demo_events += len(demo_events)
            matched = {d for d, _ in pairs}
            missed_events += [f"{episode.name}:{contract.ARMS[arm]}@{d:.2f}s" for d in demo_events if d not in matched]
            timing_errors += [p - d for d, p in pairs]

        demo_on = demo[:, 0, energy_col] > params.energy_on_above
        raw_on = predicted[:, 0, energy_col] > params.energy_on_above
        executed_on = raw_on if execute_energy is None else np.asarray(
            execute_energy(episode.t[anchors], predicted), bool)
        energy["off"] += int((~demo_on).sum())
        energy["false"] += int((~demo_on & executed_on).sum())
        energy["raw_false"] += int((~demo_on & raw_on).sum())
        energy["on"] += int(demo_on.sum())
        energy["missed"] += int((demo_on & ~executed_on).sum())
        energy["raw_missed"] += int((demo_on & ~raw_on).sum())

        for arm, cols in enumerate(tip_cols):
            p, d = predicted[:, :, cols], demo[:, :, cols]
            gain_num[arm] += float((p * d).sum())
            gain_den[arm] += float((d * d).sum())

    if n_anchors == 0:  # a gate on nothing is an error, never a PASS
        raise ValueError(f"no valid anchor in the {len(episodes)} held-out episodes "
                         f"({', '.join(e.name for e in episodes[:3])}{', …' if len(episodes) > 3 else ''}): "
                         "every observation window is invalid, nothing to gate")
    gates = []
    detected = n_demo_events - len(missed_events)
    gates.append(GateResult("jaw closing events detected", detected / n_demo_events if n_demo_events else math.nan,
                            "all", len(missed_events) == 0,
                            f"{detected}/{n_demo_events}" + (f"; missed {', '.join(missed_events[:5])}"
                                                               if missed_events else "")))
    def rate(k, n):
        return energy[k] / energy[n] if energy[n] else math.nan

    read = "raw step 0" if execute_energy is None else "executed"

    false_fire, missed_fire = rate("false", "off"), rate("missed", "on")
    gates.append(GateResult("energy false-fire", false_fire, f"<= {params.energy_false_fire_max}",
                            not false_fire > params.energy_false_fire_max,
                            f"{energy['false']}/{energy['off']} energy-off anchors, {read} "
                            f"(raw step 0: {rate('raw_false', 'off'):.3f})"))
    gates.append(GateResult("energy missed-fire", missed_fire, f"<= {params.energy_missed_fire_max}",
                            not missed_fire > params.energy_missed_fire_max,
                            f"{energy['missed']}/{energy['on']} energy-on anchors, {read} "
                            f"(raw step 0: {rate('raw_missed', 'on'):.3f})"
                            + ("" if energy["on"] else " (no energy in the held-out episodes)")))
    worst = max((abs(e) for e in timing_errors), default=math.nan)
    gates.append(GateResult("jaw timing |error| (s)", worst, f"<= {params.anchor_period_s} (one anchor)",
                            not worst > params.anchor_period_s + 1e-6,
                            f"{len(timing_errors)} matched events"
                            + (f", mean {np.mean(timing_errors):+.3f} s" if timing_errors else "")))
    for arm, name in enumerate(contract.ARMS):
        gain = gain_num[arm] / gain_den[arm] if gain_den[arm] > 0 else math.nan
        gates.append(GateResult(f"closed-loop gain {name}", gain, f">= {params.gain_min}",
                                bool(gain >= params.gain_min), "slope of predicted vs demonstrated tip displacement"))
    return GateReport(gates=gates, episodes=[e.name for e in episodes], anchors=n_anchors)


def evaluate_checkpoint(checkpoint: str, data_dir: str, params: GateParams = GateParams(), seed: int = 0,
                        device: str = "cpu", episodes: typing.Optional[list[str]] = None,
                        execute_energy: typing.Optional[EnergyExecutor] = None) -> GateReport:
    """Gates of a checkpoint's EMA policy on the held-out episodes (last 5 % in recording order) of
    `data_dir`, or on the given episode files (`execute_energy`: see evaluate_gates)."""
    import torch

    from lapdrake.learning.dataset import episode_paths, load_episodes_reporting, split_train_val
    from lapdrake.learning.policy import load_policy

    policy = load_policy(checkpoint, device=device)
    data = policy.config.data
    paths = episodes or split_train_val(episode_paths(data_dir), data.val_fraction)[1]
    held_out, skipped = load_episodes_reporting(paths, data)  # a bad file is a verdict, not the end
    if not held_out:
        raise ValueError("no held-out episode can be gated: " + "; ".join(f"{p}: {r}" for p, r in skipped[:3]))
    dataset = WindowDataset(held_out, data)
    generator = torch.Generator().manual_seed(seed)

    def predict(batch):
        return policy.predict_actions(torch.as_tensor(batch["images"]), torch.as_tensor(batch["obs"]),
                                      torch.as_tensor(batch["phase"]), torch.as_tensor(batch["timing"]),
                                      generator).cpu().numpy()

    report = evaluate_gates(held_out, dataset, predict, params, execute_energy=execute_energy)
    report.skipped = skipped
    return report
