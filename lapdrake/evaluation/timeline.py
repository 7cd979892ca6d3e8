"""The stage timeline of an evaluation: one row per episode, the time each stage was first reached."""

from __future__ import annotations

from pathlib import Path

from lapdrake.evaluation.stats import SCORED_STAGES, full_approach
from lapdrake.systems.sim.stage_monitor import STAGE_MARKERS


def plot_timeline(episodes: list[dict], path, duration_s: float | None = None, title: str = "") -> Path:
    """Writes a PNG: per episode (seed) a bar over its simulated time, a marker at each stage's first
    time, a red cross where a trocar violation ended it; full approaches are labelled on the right."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    n = len(episodes)
    fig, ax = plt.subplots(figsize=(8, 1.2 + 0.32 * max(n, 1)))
    labelled = set()

    def label(name):  # each kind of marker once in the legend
        if name in labelled:
            return None
        labelled.add(name)
        return name.replace("_", " ")
    for row, e in enumerate(episodes):
        y = n - 1 - row
        ax.plot([0, e["sim_s"]], [y, y], color="0.8", lw=4, solid_capstyle="butt", zorder=1)
        for k, stage in enumerate(SCORED_STAGES):
            t = e["stage_times_s"].get(stage)
            if t is not None:
                ax.scatter([t], [y], marker=STAGE_MARKERS[stage], color=f"C{k}", s=40, zorder=3, label=label(stage))
        if e["trocar_violation"]:
            ax.scatter([e["sim_s"]], [y], marker="x", color="red", s=80, lw=2, zorder=4,
                       label=label("trocar_violation"))
        if full_approach(e):
            ax.annotate("full", (1.0, y), xycoords=("axes fraction", "data"), xytext=(4, 0),
                        textcoords="offset points", va="center", fontsize=7, color="C2")
    ax.set_yticks(range(n), [f"seed {e['seed']}" for e in reversed(episodes)], fontsize=7)
    ax.set_xlim(0, duration_s or max((e["sim_s"] for e in episodes), default=1.0))
    ax.set_ylim(-0.7, n - 0.3)
    ax.set_xlabel("simulated time (s)")
    ax.set_title(title or "stage timeline", fontsize=9)
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12 - 1.5 / (n + 4)),
                  ncol=6, frameon=False)
    fig.tight_layout()
    from lapdrake.atomic_files import replacing
    with replacing(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path
