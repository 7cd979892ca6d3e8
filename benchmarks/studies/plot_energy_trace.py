"""Plots the energy path of traced policy episodes (benchmarks/studies/trace_episode.py), side by side:
the energy channel of every chunk, the executor's request, the interlock's grants and denials, and the
cutting jaw (commanded, measured, tissue held between its jaws).

    python benchmarks/studies/plot_energy_trace.py BEFORE.npz AFTER.npz --labels "pass-through" "latched" --out energy.png
                                                   [--xlim T0 T1]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from lapdrake.chunks import ACTION_INDEX


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("traces", nargs="+")
    parser.add_argument("--labels", nargs="+", default=None)
    parser.add_argument("--j0-energy", type=int, default=1)
    parser.add_argument("--n-exec", type=int, default=3)
    parser.add_argument("--threshold", type=float, default=0.5)
    parser.add_argument("--xlim", type=float, nargs=2, default=None, metavar=("T0", "T1"))
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = args.labels or args.traces
    fig, axes = plt.subplots(3, len(args.traces), figsize=(7 * len(args.traces), 7.5), sharex=True, squeeze=False)
    for col, (path, label) in enumerate(zip(args.traces, labels)):
        d = np.load(path)
        t = d["t"]
        summary = json.loads(str(d["summary"]))
        ax = axes[0, col]
        e = ACTION_INDEX["right.energy"]
        anchors, actions = d["chunk_anchor_s"], d["chunk_actions"]
        if len(anchors):
            j0, n = args.j0_energy, args.n_exec
            ax.plot(anchors, actions[:, j0, e], ".", ms=3, color="0.5", label=f"chunk energy, step j0={j0}")
            ax.plot(anchors, actions[:, j0:j0 + n, e].mean(axis=1), "-", lw=0.8, color="tab:blue",
                    label=f"chunk energy, mean of committed steps {j0}..{j0 + n - 1}")
        ax.plot(t, d["energy_request"], "-", lw=1.2, color="tab:orange", label="executor energy_request")
        ax.axhline(args.threshold, ls=":", color="k", lw=0.8)
        ax.set_ylabel("energy channel")
        ax.set_title(f"{label}: granted {summary['granted_s']:.1f} s, denials "
                     + ", ".join(f"{k} {v}" for k, v in summary["denials"].items() if v)
                     + f"; cut {'at %.2f s' % summary['stage_times']['cut'] if summary['stage_times']['cut'] else 'no'}",
                     fontsize=9)
        ax.legend(fontsize=7, loc="upper left")
        ax = axes[1, col]
        ax.step(t, d["energy_command"], where="post", color="tab:red", label="interlock grant (energy_command)")
        times, reasons = d["log_times"], d["log_reasons"]
        for reason, marker, color in (("SINGLE_REQUEST", "x", "tab:purple"), ("JAW_OPEN", "v", "tab:brown"),
                                      ("GRANTED", "|", "tab:red")):
            sel = reasons == reason
            if sel.any():
                ax.plot(times[sel], np.full(sel.sum(), 0.5 if reason != "GRANTED" else 1.05), marker,
                        color=color, ms=6, label=reason)
        ax.set_ylim(-0.1, 1.2)
        ax.set_ylabel("interlock")
        ax.legend(fontsize=7, loc="upper left")
        ax = axes[2, col]
        ax.plot(t, d["right_jaw_command"], color="tab:green", label="cutting jaw command")
        ax.plot(t, d["cutting_jaw_measured"], color="tab:olive", ls="--", label="cutting jaw measured (logger)")
        ax.axhline(0.1, ls=":", color="k", lw=0.8)
        ax2 = ax.twinx()
        ax2.plot(t, d["held_right"], color="0.6", lw=0.8, label="tissue points between its jaws")
        ax2.set_ylabel("held points", color="0.4")
        ax.set_ylabel("aperture (0 closed)")
        ax.set_xlabel("time (s)")
        ax.legend(fontsize=7, loc="upper left")
        ax2.legend(fontsize=7, loc="upper right")
    if args.xlim:
        axes[0, 0].set_xlim(*args.xlim)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(args.out)


if __name__ == "__main__":
    main()
