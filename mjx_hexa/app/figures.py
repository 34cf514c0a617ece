"""The report's figures as inline SVG text (matplotlib's SVG backend, text kept as <text>)."""

from __future__ import annotations

import io
import re

import numpy as np

from .plots import draw_shape_panel

# Colours of the failure reasons (the markers of failed episodes), and of the series.
REASON_COLORS = {"diverged": "tab:red", "crash_or_flip": "tab:purple", "lost_contact": "tab:orange",
                 "saturation": "tab:brown", "nonfinite": "black", "nonfinite_reward": "black"}
SERIES_COLORS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown",
                 "tab:pink", "tab:gray", "tab:olive", "tab:cyan")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def to_svg(fig, tag: str) -> str:
    """The figure as one <svg> element; its ids are prefixed with `tag` so that several figures can
    share a page (matplotlib names clip paths and markers by content hashes)."""
    import matplotlib

    plt = _plt()
    buf = io.StringIO()
    with matplotlib.rc_context({"svg.fonttype": "none", "svg.hashsalt": tag}):
        fig.savefig(buf, format="svg", metadata={"Date": None, "Creator": None})
    plt.close(fig)
    text = buf.getvalue()
    text = text[text.index("<svg"):]  # drop the XML prolog and DOCTYPE: inline in HTML
    text = re.sub(r'id="([^"]+)"', lambda m: f'id="{tag}-{m.group(1)}"', text)
    text = re.sub(r'(href="|url\()#([^")]+)', lambda m: f"{m.group(1)}#{tag}-{m.group(2)}", text)
    return text.replace("<svg ", f'<svg class="plot" data-figure="{tag}" ', 1)


def learning_curve(series, failures=(), title="Learning curve", xlabel="evaluation",
                   ylabel="reward", tag="learning-curve"):
    """Reward against evaluation index.

    Args:
      series: list of dicts with `label`, `x` (n,), `y` (n,) and optional `style` ("points" for
        every episode, "step" for a best-so-far line, "line").
      failures: list of (reason, x (k,)): failed episodes, drawn as markers along the bottom edge
        (their reward is the fixed failure reward, which would squash the axis).
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.2, 3.6))
    ys = [np.asarray(s["y"], float) for s in series if len(s["y"])]
    finite = np.concatenate([y[np.isfinite(y)] for y in ys]) if ys else np.zeros(0)
    for k, s in enumerate(series):
        x, y = np.asarray(s["x"], float), np.asarray(s["y"], float)
        c = s.get("color", SERIES_COLORS[k % len(SERIES_COLORS)])
        style = s.get("style", "line")
        if style == "points":
            ax.plot(x, y, "o", ms=4, color=c, alpha=0.7, label=s["label"])
        elif style == "step":
            ax.step(x, y, where="post", lw=2, color=c, label=s["label"])
        else:
            ax.plot(x, y, lw=1.5, color=c, label=s["label"])
    if len(finite):
        lo, hi = float(finite.min()), float(finite.max())
        pad = 0.08 * (hi - lo) if hi > lo else 1.0
        ax.set_ylim(lo - 2 * pad, hi + pad)
        bottom = lo - 1.4 * pad
    else:
        bottom = 0.0
    for reason, xs in failures:
        if len(xs):
            ax.plot(xs, np.full(len(xs), bottom), "v", ms=7, color=REASON_COLORS.get(reason, "k"),
                    label=f"failed: {reason} ({len(xs)})", linestyle="none")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    if series or failures:
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    return to_svg(fig, tag)


def drawn_shape(panels, title="Tool path on the wall against the command", tag="drawn-shape"):
    """panels: list of dicts `title`, `surface` (K, 3), `tracing` (K,), `tools` [(label, (K, 3), E_t m)]."""
    plt = _plt()
    n = max(1, len(panels))
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.6), squeeze=False)
    for ax, p in zip(axes[0], panels):
        draw_shape_panel(ax, p, colors=SERIES_COLORS[1:], lw=1.4, legend_fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return to_svg(fig, tag)


def contact_force(series, title="Normal contact force on the wall", tag="contact-force"):
    """series: list of (label, time_s (K,), force_n (K,), tracing (K,)); the trace window is shaded."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.2, 3.0))
    for k, (label, t, f, tr) in enumerate(series):
        t, f, tr = np.asarray(t), np.asarray(f), np.asarray(tr, bool)
        ax.plot(t, f, lw=1.1, color=SERIES_COLORS[(k + 1) % len(SERIES_COLORS)], label=label)
        if k == 0 and tr.any():
            ax.axvspan(t[tr][0], t[tr][-1], color="0.9", zorder=0, label="tracing")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("normal force (N)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return to_svg(fig, tag)


def parallel_coordinates(x, names, lower, upper, reward, failed, best=None,
                         title="Gains tried (parallel coordinates, colour = reward)",
                         tag="gains-tried"):
    """One polyline per evaluation over the learned gains, each axis spanning its search bounds.

    Args:
      x: (n, d) learned values; names: d axis names; lower, upper: (d,) bounds;
      reward: (n,) (NaN allowed); failed: (n,) bool, drawn dashed red; best: index to highlight.
    """
    plt = _plt()
    from matplotlib import cm, colors

    x = np.atleast_2d(np.asarray(x, float))
    n, d = x.shape
    lower, upper = np.asarray(lower, float), np.asarray(upper, float)
    z = (x - lower) / np.where(upper > lower, upper - lower, 1.0)
    reward, failed = np.asarray(reward, float), np.asarray(failed, bool)
    ok = ~failed & np.isfinite(reward)
    fig, ax = plt.subplots(figsize=(max(4.5, 1.5 * d + 2.5), 3.8))
    norm = colors.Normalize(*(np.percentile(reward[ok], [5, 100]) if ok.any() else (0, 1)))
    cmap = cm.viridis
    axis_x = np.arange(d)
    for i in np.argsort(np.where(ok, reward, -np.inf)):  # best drawn last (on top)
        if failed[i] or not np.isfinite(reward[i]):
            ax.plot(axis_x, z[i], "--", color="tab:red", lw=0.9, alpha=0.6)
        else:
            ax.plot(axis_x, z[i], color=cmap(norm(reward[i])), lw=1.1, alpha=0.85)
    if best is not None and 0 <= best < n:
        ax.plot(axis_x, z[best], color="black", lw=2.6, label="best")
        ax.legend(fontsize=7, loc="upper right")
    for j in range(d):
        ax.axvline(j, color="0.3", lw=0.8)
        ax.text(j, -0.06, f"{lower[j]:g}", ha="center", va="top", fontsize=7)
        ax.text(j, 1.06, f"{upper[j]:g}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(axis_x, names)
    ax.set_yticks([])
    ax.set_ylim(-0.15, 1.15)
    ax.set_xlim(-0.3, d - 0.7)
    ax.set_title(title, fontsize=10)
    fig.colorbar(cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, label="reward (failed: red dashed)")
    fig.tight_layout()
    return to_svg(fig, tag)


def grouped_bars(groups, series, ylabel, title, tag, failed=None):
    """Grouped bar chart: groups (G labels), series {label: (G,) values}; failed {label: (G,) bool}
    hatches the failed bars."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(max(5.0, 0.9 * len(groups) + 2), 3.4))
    width = 0.8 / max(1, len(series))
    for k, (label, vals) in enumerate(series.items()):
        pos = np.arange(len(groups)) + (k - (len(series) - 1) / 2) * width
        bars = ax.bar(pos, np.asarray(vals, float), width, label=label,
                      color=SERIES_COLORS[k % len(SERIES_COLORS)])
        for b, f in zip(bars, (failed or {}).get(label, [False] * len(groups))):
            if f:
                b.set_hatch("//")
                b.set_edgecolor("black")
    ax.set_xticks(np.arange(len(groups)), groups, rotation=30, ha="right", fontsize=7)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return to_svg(fig, tag)
