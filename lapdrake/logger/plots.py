"""The paper's Fig. 3(b, c): per-channel delay and gain against excitation frequency, measured and fitted."""

import numpy as np

COLORS = {"attitude": "#1f77b4", "depth": "#d62728", "jaw": "#2ca02c"}
MARKERS = {"roll": "o", "depression": "s", "depth": "D", "jaw": "^"}


def plot_latency(identification, filename=None, title: str | None = None):
    """Delay (ms) and gain versus frequency per channel: measured points and the fitted H(jω) curves.

    `identification` is a `lapdrake.logger.identification.LoggerIdentification`. Returns the figure and
    writes it to `filename` when given (matplotlib, Agg backend).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from matplotlib.ticker import FixedLocator, NullFormatter, NullLocator, ScalarFormatter

    fig, (ax_delay, ax_gain) = plt.subplots(1, 2, figsize=(10.0, 5.0), constrained_layout=True)
    f_all = np.concatenate([c.response.frequency_hz for c in identification.channels.values()])
    f_model = np.geomspace(f_all.min() * 0.8, f_all.max() * 1.25, 200)
    for name, c in identification.channels.items():
        color = COLORS.get(name, "k")
        fr, fit = c.response, c.fit
        delay, gain = 1e3 * fr.delay_s, fr.gain
        for axis in dict.fromkeys(fr.axis):
            m = np.array([a == axis for a in fr.axis])
            label = f"{name} ({axis})" if axis != name else name
            kw = dict(color=color, marker=MARKERS.get(axis, "o"), linestyle="none", markersize=6,
                      markerfacecolor="white" if axis == "depression" else color)
            ax_delay.plot(fr.frequency_hz[m], delay[m], label=label, **kw)
            ax_gain.plot(fr.frequency_hz[m], gain[m], **kw)
        fit_label = (f"fit {name}: L={1e3 * fit.L_s:.0f} ms, T={1e3 * fit.T_s:.0f} ms "
                     f"(L+T={1e3 * (fit.L_s + fit.T_s):.0f})")
        ax_delay.plot(f_model, 1e3 * fit.delay_s(f_model), color=color, linewidth=1.6, label=fit_label)
        ax_gain.plot(f_model, fit.gain_at(f_model), color=color, linewidth=1.6)
    endo = getattr(identification, "endoscope_ms", np.nan)
    if np.isfinite(endo):
        ax_delay.axhline(endo, color="0.4", linestyle="--", linewidth=1.0,
                         label=f"endoscope (cross-correlation): {endo:.0f} ms")
    for ax in (ax_delay, ax_gain):
        ax.set_xscale("log")
        ax.set_xlabel("excitation frequency (Hz)")
        ax.grid(True, which="both", alpha=0.3)
        ax.xaxis.set_major_locator(FixedLocator([0.2, 0.3, 0.5, 0.7, 1, 1.4, 2, 2.8]))
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_locator(NullLocator())
        ax.xaxis.set_minor_formatter(NullFormatter())
    ax_delay.set_ylabel("delay −∠G/ω (ms)")
    ax_delay.set_yscale("log")
    ax_delay.yaxis.set_major_locator(FixedLocator([2, 5, 10, 20, 50, 100, 200, 500]))
    ax_delay.yaxis.set_major_formatter(ScalarFormatter())
    ax_delay.yaxis.set_minor_formatter(NullFormatter())
    ax_delay.set_ylim(max(1.0, 0.5 * np.nanmin([1e3 * c.response.delay_s.min()
                                                for c in identification.channels.values()])), 600)
    ax_delay.set_title("(b) delay per channel")
    ax_gain.set_ylabel("gain |G|")
    ax_gain.set_ylim(0, 1.1)
    ax_gain.axvline(1.0, color="0.7", linewidth=0.8)
    ax_gain.set_title("(c) gain per channel")
    handles, labels = ax_delay.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(title or f"Per-channel latency, {identification.generation} logger "
                 f"({identification.truth_source} ground truth)", fontsize=11)
    if filename is not None:
        fig.savefig(filename, dpi=130)
    return fig
