"""An inventory of a corpus that a researcher reads before training (`lapdrake corpus check DIR`).

Per episode: duration, each stream's rate, packet loss, the sides `session.json` claims and those the jaw
statistics give, Hall saturation repairs, the labels, the clock check, and the quality filter's verdict
with its reasons (corpus.quality). A bad episode never stops the inventory: an unreadable one is a row
with its reason. Totals count episodes found, readable and kept, and the drops by reason, the numbers
the paper reports (in vivo 1,003 raw → 868 released → 849 used; ex vivo 585 → 533).

Clock check (in vivo): the release's `timestamp` is each board's clock mapped to host time with the
session's clock probes, transport delay removed. lapdrake maps the same `device_ms` against the raw
receive times `pc_recv` by its own lower envelope (logger.clock); the envelope sits on the fastest
packets, so it lies later than the release's mapping by the link's minimum transport delay. The median
and spread of the difference are reported per board: a few ms is expected, more (or a drift across the
episode) means the release's mapping and the receive stamps disagree.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from pathlib import Path

import numpy as np

from lapdrake.contract import ARMS, LOGGER_CHANNELS
from lapdrake.corpus.discover import episode_sources
from lapdrake.corpus.episode import CorpusError, Episode, ReadOptions
from lapdrake.corpus.quirks import axis_label
from lapdrake.escaping import csv_cell
from lapdrake.corpus.quality import QualityThresholds, check_episode, packet_loss
from lapdrake.atomic_files import write_text_atomically
from lapdrake.json_values import finite_json


@dataclasses.dataclass
class EpisodeRow:
    name: str
    generation: str = ""
    readable: bool = True
    kept: bool = False
    reasons: tuple = ()
    duration_s: float = float("nan")
    frames: int = 0
    camera_fps: float = float("nan")
    rate_hz: dict = dataclasses.field(default_factory=dict)         # "left.imu" -> Hz
    packet_loss: dict = dataclasses.field(default_factory=dict)     # "left.imu" -> fraction
    boards: dict = dataclasses.field(default_factory=dict)          # arm -> board
    sides_session: dict | None = None
    sides_jaw: dict | None = None
    side_source: str = ""
    repairs: tuple = ()
    labelled: bool = False
    clock_check_ms: dict = dataclasses.field(default_factory=dict)  # board -> {median, p5, p95}
    imu_shaft_axis: dict = dataclasses.field(default_factory=dict)  # arm -> quirks.check_shaft_axis verdict
    video: str = ""                                                 # "" when the clip is there, else why not
    links_outside: tuple = ()                                       # "path -> target" of links out of the corpus

    def flat(self) -> dict:
        """One CSV row: nested fields spread into columns."""
        row = {"name": self.name, "generation": self.generation, "readable": self.readable, "kept": self.kept,
               "reasons": "; ".join(self.reasons), "duration_s": _round(self.duration_s), "frames": self.frames,
               "camera_fps": _round(self.camera_fps), "side_source": self.side_source,
               "sides_session": _sides(self.sides_session), "sides_jaw": _sides(self.sides_jaw),
               "boards": _sides(self.boards), "repairs": "; ".join(self.repairs), "labelled": self.labelled,
               "video": self.video or "ok", "links_outside": "; ".join(self.links_outside)}
        for arm in ARMS:
            for channel in LOGGER_CHANNELS:
                key = f"{arm}.{channel}"
                row[f"rate_hz.{key}"] = _round(self.rate_hz.get(key, float("nan")), 1)
                row[f"packet_loss.{key}"] = _round(self.packet_loss.get(key, float("nan")), 4)
            board = self.boards.get(arm)
            check = self.clock_check_ms.get(board, {}) if board else {}
            row[f"clock_check_ms.{arm}"] = _round(check.get("median", float("nan")), 2)
            axis = self.imu_shaft_axis.get(arm) or {}
            row[f"imu_shaft_axis.{arm}"] = axis_label(axis)
            row[f"imu_shaft_axis_deg.{arm}"] = _round(axis.get("angle_deg", float("nan")), 1)
        return {key: csv_cell(value) for key, value in row.items()}


def _round(x, digits: int = 3):
    return "" if x is None or not np.isfinite(x) else round(float(x), digits)


def _sides(sides) -> str:
    return "" if not sides else " ".join(f"{arm}={sides.get(arm)}" for arm in ARMS)


def clock_check(episode: Episode) -> dict:
    """board -> {median, p5, p95} of (lower envelope of device_ms vs pc_recv) − timestamp, ms.

    Empty for an episode without receive times (ex vivo, MCAP recordings)."""
    from lapdrake.logger.clock import lower_envelope_fit
    out = {}
    for arm in ARMS:
        extra = episode.extras.get(arm, {})
        if not {"pc_recv", "device_ms", "timestamp"} <= set(extra):
            continue
        board = np.asarray(extra["device_ms"], float) / 1000.0
        receive, released = np.asarray(extra["pc_recv"], float), np.asarray(extra["timestamp"], float)
        ok = np.isfinite(board) & np.isfinite(receive) & np.isfinite(released)
        if ok.sum() < 10:
            continue
        try:
            mapped = lower_envelope_fit(board[ok], receive[ok]).to_host(board[ok])
        except (RuntimeError, ValueError):  # no envelope through these stamps: no clock check to report
            continue
        diff_ms = (mapped - released[ok]) * 1e3
        name = episode.metadata.get("board_ids", {}).get(arm, arm)
        out[name] = {"median": float(np.median(diff_ms)), "p5": float(np.percentile(diff_ms, 5)),
                     "p95": float(np.percentile(diff_ms, 95))}
    return out


def inspect_episode(name: str, episode: Episode, thresholds: QualityThresholds | None = None) -> EpisodeRow:
    report = check_episode(episode, thresholds)
    row = EpisodeRow(name=name, generation=episode.generation, kept=report.ok, reasons=report.reasons,
                     duration_s=episode.duration_s, frames=len(episode.frame_times_s),
                     labelled=episode.phase_boundaries_s is not None,
                     boards=dict(episode.metadata.get("board_ids", {})),
                     sides_session=episode.metadata.get("sides_session"),
                     sides_jaw=episode.metadata.get("sides_jaw"),
                     side_source=str(episode.metadata.get("side_source", "")),
                     repairs=tuple(episode.metadata.get("repairs", ())),
                     imu_shaft_axis=dict(episode.metadata.get("imu_shaft_axis") or {}),
                     video=str(episode.metadata.get("video_problem") or ""))
    frames = np.asarray(episode.frame_times_s, float)
    if len(frames) > 1 and frames[-1] > frames[0]:
        row.camera_fps = (len(frames) - 1) / (frames[-1] - frames[0])
    for arm in ARMS:
        for channel, samples in episode.loggers[arm].items():
            key = f"{arm}.{channel}"
            host = np.asarray(samples.host_time_s, float)
            if len(host) > 1 and host[-1] > host[0]:
                row.rate_hz[key] = (len(host) - 1) / (host[-1] - host[0])
            row.packet_loss[key] = packet_loss(np.asarray(samples.board_time_s, float))
    row.clock_check_ms = clock_check(episode)
    return row


def inventory(path, thresholds: QualityThresholds | None = None, progress: bool = False,
              options: ReadOptions = ReadOptions()) -> list[EpisodeRow]:
    """Every episode under `path`, read and checked; never raises for one bad episode (an exception that
    is not a CorpusError is a lapdrake bug, still reported as the episode's verdict)."""
    from tqdm import tqdm
    rows = []
    sources = episode_sources(path, options)
    for source in tqdm(sources, disable=not progress, unit="episode", desc="checking"):
        links = tuple(f"{p} -> {t}" for p, t in source.links_outside)
        try:
            episode = source.load()
            row = inspect_episode(source.name, episode, thresholds)
        except CorpusError as e:
            rows.append(EpisodeRow(name=source.name, readable=False, reasons=(str(e),), links_outside=links))
            continue
        except Exception as e:  # noqa: BLE001 — one episode's verdict, never the end of the inventory
            rows.append(EpisodeRow(name=source.name, readable=False, links_outside=links,
                                   reasons=(f"unreadable: {source.path}: internal error {type(e).__name__}: "
                                            f"{str(e).splitlines()[0][:160] if str(e) else ''}",)))
            continue
        row.links_outside = links
        rows.append(row)
    return rows


def _reason_kind(reason: str) -> str:
    """The filter a reason belongs to, for the totals (the text before its first detail)."""
    for kind in ("packet loss", "rate", "truncated", "missing phase labels", "labels", "excluded",
                 "ends early", "NaN", "non-monotonic time", "unreadable", "no labels"):
        if reason.startswith(kind):
            return kind
    return reason.split(":")[0]


def totals(rows: list[EpisodeRow]) -> dict:
    dropped: dict = {}
    for row in rows:
        if not row.kept:
            for kind in sorted({_reason_kind(r) for r in row.reasons} or {"unknown"}):
                dropped[kind] = dropped.get(kind, 0) + 1
    kept = [r for r in rows if r.kept]
    return {"episodes": len(rows), "readable": sum(r.readable for r in rows), "kept": len(kept),
            "kept_minutes": round(sum(r.duration_s for r in kept) / 60.0, 2),
            "dropped_by_reason": dropped,
            "side_overrides": sum(r.side_source.startswith("jaw statistics") for r in rows),
            "hall_repairs": sum(any("hall saturation" in x for x in r.repairs) for r in rows),
            "imu_axis_corrections": sum(any("IMU shaft axis" in x for x in r.repairs) for r in rows),
            "without_video": sum(bool(r.video) for r in rows if r.readable),
            "links_outside": sum(len(r.links_outside) for r in rows)}


def to_csv(rows: list[EpisodeRow]) -> str:
    flat = [r.flat() for r in rows]
    if not flat:
        return ""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(flat[0]))
    writer.writeheader()
    writer.writerows(flat)
    return buffer.getvalue()


def to_json(rows: list[EpisodeRow]) -> str:
    return json.dumps(finite_json({"totals": totals(rows), "episodes": [dataclasses.asdict(r) for r in rows]}),
                      indent=1, default=lambda x: x.item() if hasattr(x, "item") else str(x))


def table(rows: list[EpisodeRow]) -> str:
    """A plain-text table, one line per episode, then the totals."""
    lines = [f"{'episode':34s} {'dur s':>6s} {'imu Hz L/R':>11s} {'loss % L/R':>11s} {'sides':>12s} "
             f"{'clock ms L/R':>13s} {'imu axis L/R':>24s}  verdict"]
    for r in rows:
        if not r.readable:
            lines.append(f"{r.name:34s} {'':>6s} {'':>11s} {'':>11s} {'':>12s} {'':>13s} {'':>24s}  "
                         f"unreadable: {r.reasons[0]}")
            continue
        rate = "/".join(f"{r.rate_hz.get(f'{a}.imu', float('nan')):.0f}" for a in ARMS)
        loss = "/".join(f"{100 * max(v for k, v in r.packet_loss.items() if k.startswith(a)):.1f}" for a in ARMS)
        sides = {"session.json": "session", "instrument folder": "folder"}.get(
            r.side_source, "jaw" if "jaw" in r.side_source else r.side_source[:12])
        clock = "/".join(f"{r.clock_check_ms[r.boards[a]]['median']:.1f}" if r.boards.get(a) in r.clock_check_ms
                         else "-" for a in ARMS)
        axes = "/".join(axis_label(r.imu_shaft_axis.get(a)) or "-" for a in ARMS)
        verdict = "keep" if r.kept else "drop: " + "; ".join(r.reasons)
        if r.repairs:
            verdict += "  [repaired: " + "; ".join(r.repairs) + "]"
        if r.video:
            verdict += f"  [no video: {r.video}]"
        lines.append(f"{r.name:34s} {r.duration_s:6.1f} {rate:>11s} {loss:>11s} {sides:>12s} {clock:>13s} {axes:>24s}  "
                     f"{verdict}")
    t = totals(rows)
    lines.append(f"\n{t['episodes']} episodes, {t['readable']} readable, {t['kept']} kept "
                 f"({t['kept_minutes']} min); sides from jaw statistics in {t['side_overrides']}, "
                 f"Hall saturation repaired in {t['hall_repairs']}")
    for kind, n in sorted(t["dropped_by_reason"].items(), key=lambda kv: -kv[1]):
        lines.append(f"  dropped for {kind}: {n}")
    links = [(r.name, link) for r in rows for link in r.links_outside]
    if links:
        lines.append(f"links outside the corpus ({len(links)}; read only with --follow-links):")
        lines += [f"  {name}: {link}" for name, link in links]
    return "\n".join(lines)


def write_reports(rows: list[EpisodeRow], csv_path: str | Path | None = None, json_path: str | Path | None = None):
    if csv_path:
        write_text_atomically(csv_path, to_csv(rows))
    if json_path:
        write_text_atomically(json_path, to_json(rows) + "\n")


def plot(rows: list[EpisodeRow], path, thresholds: QualityThresholds | None = None) -> None:
    """One figure a researcher can take in at a glance: per-episode duration, the IMU rate and the
    worst channel's packet loss against the filter thresholds, kept episodes in blue, dropped in red."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lapdrake.corpus.quality import THRESHOLDS

    readable = [r for r in rows if r.readable]
    # Each episode against its own generation's thresholds (the ex-vivo logger logs at 60 Hz by design).
    th = [thresholds or THRESHOLDS.get(r.generation, QualityThresholds()) for r in readable]
    kept = np.array([r.kept for r in readable], bool)
    x = np.arange(len(readable))
    duration = np.array([r.duration_s for r in readable])
    rate = np.array([min((r.rate_hz.get(f"{a}.imu", np.nan) for a in ARMS), default=np.nan) for r in readable])
    loss = np.array([100 * max(r.packet_loss.values(), default=np.nan) for r in readable])
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    for ax, values, label, limits in (
            (axes[0], duration, "duration (s)", None),
            (axes[1], rate, "IMU rate, slower arm (Hz)", [t.min_rate_hz for t in th]),
            (axes[2], loss, "packet loss, worst channel (%)", [100 * t.max_packet_loss for t in th])):
        ax.bar(x[kept], values[kept], color="tab:blue", label="kept")
        ax.bar(x[~kept], values[~kept], color="tab:red", label="dropped")
        if limits is not None:
            ax.scatter(x, limits, marker="_", s=400, color="k", label="filter threshold", zorder=3)
        ax.set_ylabel(label)
    if len(readable) <= 40:
        axes[2].set_xticks(x, [r.name.split("/")[-1] for r in readable], rotation=90, fontsize=7)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[2].set_xlabel(f"episode (recording order); unreadable: {len(rows) - len(readable)}")
    t = totals(rows)
    fig.suptitle(f"{t['episodes']} episodes, {t['readable']} readable, {t['kept']} kept ({t['kept_minutes']} min)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
