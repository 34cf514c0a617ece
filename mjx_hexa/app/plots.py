"""Figures of episodes: the drawn shapes on the wall plane and contact-force traces."""

from __future__ import annotations

import numpy as np

from ..sim.model import FRICTION_PRESETS

_COLORS = ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange")


def _mpl():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def add_footer(path: str, text: str) -> None:
    """Append a footer (e.g. the physics setting a figure was made with) below a PNG, wrapped to
    its width; the figure's pixels are unchanged."""
    import textwrap

    plt = _mpl()
    img = plt.imread(path)
    h, w = img.shape[:2]
    lines = textwrap.wrap(text, max(20, int(w / 6.6)))  # 9 pt at 100 dpi: about 6 px a character
    band = 10 + 15 * len(lines)
    dpi = 100
    fig = plt.figure(figsize=(w / dpi, (h + band) / dpi), dpi=dpi)
    ax = fig.add_axes((0, band / (h + band), 1, h / (h + band)))
    ax.imshow(img, interpolation="none", aspect="auto")
    ax.axis("off")
    fig.text(0.01, 0.5 * band / (h + band), "\n".join(lines), fontsize=9, va="center", color="0.3")
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def physics_label(record: dict | None) -> str:
    """The physics setting of a study's results, from its config.json's "physics_record" (before
    2026-12-24: "physics", a record of the MJX step)."""
    record = record or {}
    p = record.get("physics_record")
    if p is None and isinstance(record.get("physics"), dict):
        p = record["physics"]
    if not p:
        return ("physics: not recorded (results of before 2026-12-15: 1-iteration Newton solver, "
                "Euler motor filter, a bouncing contact)")
    if p.get("step") == "fused":
        return (f"physics: fused step (mjx_hexa/sim/fused.py: MJX's contact model, its constraint "
                f"solved exactly), motor lag {p['motor_dyntype']}")
    return (f"physics: MuJoCo Newton solver, {p['solver_iterations']} iterations "
            f"({p['solver_ls_iterations']} line search), motor lag {p['motor_dyntype']}")


def surface_label(mu: float) -> str:
    for name, value in FRICTION_PRESETS.items():
        if abs(value - mu) < 1e-6:
            return f"{name} (mu = {mu:.2f})"
    return f"mu = {mu:.2f}"


def _tracking_label(label, et):
    return f"{label} (E_t = {100 * et:.1f} cm)" if np.isfinite(et) else f"{label} (failed)"


def draw_shape_panel(ax, panel, colors=_COLORS, lw=1.3, legend_fontsize=6.5):
    """One panel on `ax`: the commanded path (dashed) and each tool path in the wall plane (y, z).

    panel: dict with `title`, `surface` (K, 3), `tracing` (K,) bool and `tools`, a list of
    (label, tool positions (K, 3), E_t m; NaN for a failed episode)."""
    tr = np.asarray(panel["tracing"], bool)
    s = np.asarray(panel["surface"])[tr]
    ax.plot(s[:, 1], s[:, 2], "k--", lw=1.2, label="command")
    for k, (label, tool, et) in enumerate(panel["tools"]):
        t = np.asarray(tool)[tr]
        ax.plot(t[:, 1], t[:, 2], color=colors[k % len(colors)], lw=lw,
                label=_tracking_label(label, float(et)))
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(panel["title"], fontsize=9)
    ax.set_xlabel("y on wall (m)")
    ax.set_ylabel("z on wall (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=legend_fontsize, loc="upper right")


def plot_drawn_shapes(panels, path, title="Drawn shapes on the wall"):
    """Commanded path against the tool path in the wall plane (y, z), one panel per entry.

    panels: list of rows; each row a list of dicts with keys `title`, `surface` (K, 3) commanded
    surface points, `tracing` (K,) bool, and `tools`: list of (label, tool positions (K, 3), E_t m).
    """
    plt = _mpl()
    nrows, ncols = len(panels), max(len(r) for r in panels)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.3 * ncols, 3.4 * nrows), squeeze=False)
    for i, row in enumerate(panels):
        for j in range(ncols):
            ax = axes[i][j]
            if j >= len(row):
                ax.axis("off")
                continue
            draw_shape_panel(ax, row[j])
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_contact_forces(series, path, title="Normal contact force while tracing"):
    """series: list of (label, time_s (K,), force_n (K,), tracing (K,))."""
    plt = _mpl()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for k, (label, t, f, tr) in enumerate(series):
        tr = np.asarray(tr, bool)
        ax.plot(np.asarray(t)[tr], np.asarray(f)[tr], color=_COLORS[k % len(_COLORS)], lw=1, label=label)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("normal force (N)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
