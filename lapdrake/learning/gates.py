"""Event-level acceptance gates of a policy checkpoint on held-out episodes (paper Sec. IV-C, docs/design.md §5).

Offline action error does not select a policy (it is even anti-correlated with closed-loop safety), so a
checkpoint is accepted by pre-registered gates on the last 5 % of episodes in recording order.

Anchors. In each held-out episode the policy is queried at anchors `anchor_period_s` apart (the policy
rate: 0.1 s at 10 Hz, 0.2 s at 5 Hz), each at the latest camera sample at or before t_0 + a * period, with
the recorded observation window, the labelled phase and timing channels (the "manual phase" setting),
and a fixed DDIM seed. The demonstrated stream of a channel is, at 10 Hz, the first m = period * 10 Hz
steps of every anchor's recorded chunk, concatenated.

One reading for every gate. The *executed* stream (`execute`; `lapdrake gates` passes
lapdrake.evaluation.executed_stream) is what the closed loop executes: the anchors' chunks published to
a ChunkExecutor with the scenario's executor parameters, each at its anchor time, and its jaw commands
and energy request read once per action period, each labelled with the time its executed step is for
(anchor + step index / 10 Hz). With the energy latch a chunk's request is its committed energy steps'
mean with hysteresis, only with the cutting jaw commanded closed, and committed for n_exec periods; the
jaws are the committed steps of the adopted chunks. The jaw and energy gates all read that stream. The
*raw* stream, step 0 … m−1 of every anchor's chunk (lapdrake before issue 12 gated energy on it, before
issue 21 the jaw), is reported beside each figure (`raw_value`, and in the detail); without `execute`
the gates read the raw stream. Then:

1. jaw events detected: a jaw-closing event of an arm is a fall of its aperture below
   `jaw_closed_below` after it was above `jaw_open_above`. Every demonstrated event must be matched by a
   predicted event of the same arm and episode within `event_match_window_s` (greedy, nearest first).
2. energy false-fire <= 0.05: the fraction of demonstrated energy-off samples at which the energy is on;
   energy missed-fire <= 0.30: the fraction of demonstrated energy-on samples at which it is off (a
   sample of the stream against the demonstrated energy at the time it is for). A corpus with no
   energy-on step has no missed-fire rate (n/a, passes).
3. jaw timing within one anchor: every matched event is at most `anchor_period_s` early or late,
   reported in milliseconds.
4. closed-loop gain >= 0.8, per arm: the least-squares slope through the origin of predicted against
   demonstrated tip displacement over the whole chunk,
       gain = sum_{a, j} <p_aj, d_aj> / sum_{a, j} <d_aj, d_aj>,
   with p_aj, d_aj the (dx, dy, dz) of step j of anchor a's predicted and demonstrated chunk (tip frame of
   the anchor). 1 = the policy moves as far as the surgeon along the surgeon's direction; a policy that
   hesitates or drifts sideways scores below; one that does nothing scores 0.

Resolution. Each figure has one: the stream's sample period for the jaw timing (100 ms at 10 Hz), one
sample for a rate (1 / the samples it counts). A gate passes when its figure clears the threshold by at
least the resolution; one that clears it by less (or exceeds it by float slack: the jaw timing once
"passed" at 100.00014 ms against 100 ms) is reported AT LIMIT, which is not a pass: the checkpoint is
not accepted on it.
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


PASS, AT_LIMIT, FAIL = "pass", "at the limit", "fail"


@dataclasses.dataclass
class GateResult:
    """One gate: `value` on the gated (executed) reading, `raw_value` on the raw one, in `unit`;
    `status` PASS, AT_LIMIT (cleared by less than `resolution`) or FAIL; `passed` only for PASS."""

    name: str
    value: float
    threshold: str
    passed: bool
    detail: str = ""
    status: str = ""
    unit: str = ""
    resolution: float = 0.0
    raw_value: float = math.nan
    reading: str = "executed"

    def __post_init__(self):
        if not self.status:
            self.status = PASS if self.passed else FAIL


def gate_status(value: float, limit: float, resolution: float, upper: bool = True,
                nan_passes: bool = True) -> str:
    """PASS when `value` clears `limit` (an upper bound, or a lower one with upper=False) by at least
    `resolution`; AT_LIMIT when it clears it by less, or misses it by float slack (a thousandth of the
    resolution, 1e-9 without one); FAIL otherwise. A NaN (nothing to gate) passes when `nan_passes`."""
    if not math.isfinite(value):
        return PASS if nan_passes else FAIL
    margin = (limit - value) if upper else (value - limit)
    slack = 1e-3 * resolution if resolution > 0 else 1e-9
    if margin >= resolution - slack:
        return PASS
    return AT_LIMIT if margin >= -slack else FAIL


def _gate(name, value, threshold, status, detail, unit="", resolution=0.0, raw_value=math.nan,
          reading="executed") -> "GateResult":
    return GateResult(name, value, threshold, status == PASS, detail, status, unit, resolution, raw_value,
                      reading)


@dataclasses.dataclass(frozen=True)
class ExecutedStream:
    """What the closed loop executes from a sequence of chunks (lapdrake.evaluation.executed_stream):
    jaw_times_s (K,) and jaw (K, len(ARMS)) commanded apertures; energy_times_s (K,) and energy (K,)
    bool requests; each sample labelled with the time its executed chunk step is for."""

    jaw_times_s: np.ndarray
    jaw: np.ndarray
    energy_times_s: np.ndarray
    energy: np.ndarray


@dataclasses.dataclass
class GateReport:
    gates: list[GateResult]
    episodes: list[str]
    anchors: int
    skipped: list = dataclasses.field(default_factory=list)  # (file, reason) of held-out episodes left out

    @property
    def passed(self) -> bool:
        return all(g.passed for g in self.gates)

    @property
    def verdict(self) -> str:
        """ACCEPTED (every gate passes), AT LIMIT (none fails, one or more only at the limit) or
        REJECTED."""
        if self.passed:
            return "ACCEPTED"
        return "REJECTED" if any(g.status == FAIL for g in self.gates) else "AT LIMIT"

    def to_dict(self) -> dict:
        def clean(v):
            return None if isinstance(v, float) and not math.isfinite(v) else v

        return {"passed": self.passed, "verdict": self.verdict, "episodes": self.episodes, "anchors": self.anchors,
                "skipped": [list(s) for s in self.skipped],
                "gates": [{k: clean(v) for k, v in dataclasses.asdict(g).items()} for g in self.gates]}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    def table(self) -> str:
        def number(v):
            return "n/a" if not math.isfinite(v) else f"{v:.3f}"

        rows = [("gate", "value", "raw step 0", "threshold", "result", "detail")]
        rows += [(g.name, number(g.value), number(g.raw_value), g.threshold, g.status.upper(), g.detail)
                 for g in self.gates]
        widths = [max(len(r[c]) for r in rows) for c in range(len(rows[0]))]
        lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows]
        lines.insert(1, "  ".join("-" * w for w in widths))
        at_limit = [g.name for g in self.gates if g.status == AT_LIMIT]
        lines.append(f"{self.verdict}: {len(self.episodes)} held-out episodes, {self.anchors} anchors"
                     + (f"; at the limit (not passed): {', '.join(at_limit)}" if at_limit else ""))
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


StreamExecutor = typing.Callable[[np.ndarray, np.ndarray], ExecutedStream]


def _raw_stream(times: np.ndarray, executed: np.ndarray, anchor_times: np.ndarray, chunks: np.ndarray,
                energy_on_above: float) -> ExecutedStream:
    jaw_cols = [ACTION_INDEX[f"{arm}.jaw"] for arm in contract.ARMS]
    return ExecutedStream(times, executed[:, jaw_cols], anchor_times,
                          chunks[:, 0, ACTION_INDEX["right.energy"]] > energy_on_above)


def _at(times: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """values at the latest sample at or before each t (1 ms tolerance, clamped to the first)."""
    return values[np.clip(np.searchsorted(times, np.asarray(t) + 1e-3, side="right") - 1, 0, len(times) - 1)]


def evaluate_gates(episodes: typing.Sequence[Episode], dataset: WindowDataset, predict: PredictFn,
                   params: GateParams = GateParams(), batch_size: int = 32,
                   execute: typing.Optional[StreamExecutor] = None) -> GateReport:
    """Gates of `predict` (a batch of windows -> (B, 16, 11) raw chunks) on `episodes` (= dataset's).

    execute(anchor_times_s (A,), chunks (A, 16, 11)) -> ExecutedStream: what the closed loop executes
    (lapdrake.evaluation.executed_stream: the ChunkExecutor's jaw commands and energy request); every
    jaw and energy gate reads it, the raw stream beside. None gates the raw stream (steps 0 … m−1 of
    each chunk, energy at step 0)."""
    m = max(1, int(round(params.anchor_period_s * contract.ACTION_RATE_HZ)))
    step_s = 1.0 / contract.ACTION_RATE_HZ
    jaw_cols = [ACTION_INDEX[f"{arm}.jaw"] for arm in contract.ARMS]
    tip_cols = [[ACTION_INDEX[f"{arm}.{f}"] for f in ("dx", "dy", "dz")] for arm in contract.ARMS]
    energy_col = ACTION_INDEX["right.energy"]
    readings = ("executed", "raw") if execute is not None else ("raw",)

    jaw = {r: {"events": 0, "missed": [], "errors": []} for r in readings}
    energy = {r: {"off": 0, "false": 0, "on": 0, "missed": 0} for r in readings}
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
        anchor_t = episode.t[anchors]
        times = (anchor_t[:, None] + step_s * np.arange(m)[None, :]).reshape(-1)
        raw, demonstrated = predicted[:, :m].reshape(-1, predicted.shape[-1]), demo[:, :m].reshape(-1, demo.shape[-1])
        streams = {"raw": _raw_stream(times, raw, anchor_t, predicted, params.energy_on_above)}
        if execute is not None:
            streams["executed"] = execute(anchor_t, predicted)
        demo_energy_on = demonstrated[:, energy_col] > params.energy_on_above

        for reading, stream in streams.items():
            order = np.argsort(stream.jaw_times_s, kind="stable")
            for arm, col in enumerate(jaw_cols):
                demo_events = closing_events(times, demonstrated[:, col], params.jaw_closed_below, params.jaw_open_above)
                pred_events = closing_events(stream.jaw_times_s[order], stream.jaw[order, arm],
                                             params.jaw_closed_below, params.jaw_open_above)
                pairs = match_events(demo_events, pred_events, params.event_match_window_s)
                matched = {d for d, _ in pairs}
                jaw[reading]["events"] += len(demo_events)
                jaw[reading]["missed"] += [f"{episode.name}:{contract.ARMS[arm]}@{d:.2f}s"
                                           for d in demo_events if d not in matched]
                jaw[reading]["errors"] += [p - d for d, p in pairs]
            if len(stream.energy_times_s):
                demo_on = _at(times, demo_energy_on, stream.energy_times_s)
                on = np.asarray(stream.energy, bool)
                e = energy[reading]
                e["off"] += int((~demo_on).sum())
                e["false"] += int((~demo_on & on).sum())
                e["on"] += int(demo_on.sum())
                e["missed"] += int((demo_on & ~on).sum())

        for arm, cols in enumerate(tip_cols):
            p, d = predicted[:, :, cols], demo[:, :, cols]
            gain_num[arm] += float((p * d).sum())
            gain_den[arm] += float((d * d).sum())

    if n_anchors == 0:  # a gate on nothing is an error, never a PASS
        raise ValueError(f"no valid anchor in the {len(episodes)} held-out episodes "
                         f"({', '.join(e.name for e in episodes[:3])}{', …' if len(episodes) > 3 else ''}): "
                         "every observation window is invalid, nothing to gate")
    gated = readings[0]
    read = "executed" if gated == "executed" else "raw step 0"

    def detected(r):
        n = jaw[r]["events"]
        return (n - len(jaw[r]["missed"])) / n if n else math.nan

    gates = []
    j = jaw[gated]
    n_detected = j["events"] - len(j["missed"])
    gates.append(_gate("jaw closing events detected", detected(gated), "all",
                       PASS if not j["missed"] else FAIL,
                       f"{n_detected}/{j['events']} ({read}; raw step 0: {detected('raw'):.3f})"
                       + (f"; missed {', '.join(j['missed'][:5])}" if j["missed"] else ""),
                       unit="fraction", raw_value=detected("raw"), reading=read))

    def rate(r, k, n):
        return energy[r][k] / energy[r][n] if energy[r][n] else math.nan

    e = energy[gated]
    for name, k, n, limit in (("energy false-fire", "false", "off", params.energy_false_fire_max),
                              ("energy missed-fire", "missed", "on", params.energy_missed_fire_max)):
        value, resolution = rate(gated, k, n), (1.0 / e[n] if e[n] else 0.0)
        gates.append(_gate(name, value, f"<= {limit}", gate_status(value, limit, resolution),
                           f"{e[k]}/{e[n]} energy-{n} samples, {read} (raw step 0: {rate('raw', k, n):.3f})"
                           + ("" if e[n] or n == "off" else " (no energy in the held-out episodes)"),
                           unit="fraction", resolution=resolution, raw_value=rate("raw", k, n), reading=read))

    def worst_ms(r):
        return 1e3 * max((abs(x) for x in jaw[r]["errors"]), default=math.nan)

    limit_ms, resolution_ms = 1e3 * params.anchor_period_s, 1e3 * step_s
    errors = j["errors"]
    gates.append(_gate("jaw timing |error| (ms)", worst_ms(gated),
                       f"<= {limit_ms:.0f} ms (one anchor)",
                       gate_status(worst_ms(gated), limit_ms, resolution_ms),
                       f"{len(errors)} matched events, {read}"
                       + (f", mean {1e3 * np.mean(errors):+.0f} ms" if errors else "")
                       + f", resolution {resolution_ms:.0f} ms (raw step 0: {worst_ms('raw'):.0f} ms)",
                       unit="ms", resolution=resolution_ms, raw_value=worst_ms("raw"), reading=read))
    for arm, name in enumerate(contract.ARMS):
        gain = gain_num[arm] / gain_den[arm] if gain_den[arm] > 0 else math.nan
        gates.append(_gate(f"closed-loop gain {name}", gain, f">= {params.gain_min}",
                           gate_status(gain, params.gain_min, 0.0, upper=False, nan_passes=False),
                           "slope of predicted vs demonstrated tip displacement (whole chunk)",
                           raw_value=gain, reading="chunk"))
    return GateReport(gates=gates, episodes=[e.name for e in episodes], anchors=n_anchors)


def evaluate_checkpoint(checkpoint: str, data_dir: str, params: GateParams = GateParams(), seed: int = 0,
                        device: str = "cpu", episodes: typing.Optional[list[str]] = None,
                        execute: typing.Optional[StreamExecutor] = None) -> GateReport:
    """Gates of a checkpoint's EMA policy on the held-out episodes (last 5 % in recording order) of
    `data_dir`, or on the given episode files (`execute`: see evaluate_gates)."""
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

    report = evaluate_gates(held_out, dataset, predict, params, execute=execute)
    report.skipped = skipped
    return report
