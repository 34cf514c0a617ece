"""Figures and tables of the hexarotor study, from its results only (never re-simulates).

  python -m experiments.hexarotor.plot --results results/hexarotor/small
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np

from mjx_hexa.app.plots import (
    add_footer,
    physics_label,
    plot_contact_forces,
    plot_drawn_shapes,
    surface_label,
)
from mjx_hexa.sim.failure import FAILURE_NAMES
from mjx_hexa.sim.gains import search_space
from mjx_hexa.sim.model import FRICTION_PRESETS


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def paired_vs(values: dict, ref: str, higher_is_better: bool) -> dict:
    """{method: [mean, 95 % half-width]} of each method's shortfall against `ref`, paired over runs
    (values: method -> per-run values in the same run order): ref - method where higher is better
    (rewards), method - ref where lower is (E_t), so a positive mean says worse than ref."""
    r = np.asarray(values[ref], float)
    sign = 1.0 if higher_is_better else -1.0
    return {m: list(map(float, mean_ci(sign * (r - np.asarray(v, float))))) for m, v in values.items() if m != ref}


def per_variant(a, cell_idx, variants: int, mean=np.nanmean):
    """(runs,) -> (variants,): the mean over each task variant's seeds (cell_idx: (runs,))."""
    a = np.asarray(a, float)
    return np.array([mean(a[cell_idx == i]) for i in range(variants)])


def versus_per_variant(ref_means, means) -> dict:
    """On how many variants a method's mean E_t (per_variant) is at or below the reference's, and
    within 10 % of it."""
    ref_means, means = np.asarray(ref_means), np.asarray(means)
    return dict(at_or_below=int(np.sum(means <= ref_means)),
                within_10_percent=int(np.sum(means <= 1.1 * ref_means)), variants=len(ref_means))


def mean_ci(a, axis=0):
    """Mean and half-width of a 95% t-interval along `axis`."""
    from scipy import stats

    a = np.asarray(a, float)
    n = a.shape[axis]
    m = a.mean(axis)
    if n < 2:
        return m, np.zeros_like(m)
    se = a.std(axis, ddof=1) / np.sqrt(n)
    return m, se * stats.t.ppf(0.975, n - 1)


def _load(path):
    return json.load(open(path)) if os.path.exists(path) else None


def best_so_far(y):
    return np.maximum.accumulate(y, axis=-1)


def learning_curves(res, npz, figdir):
    plt = _plt()
    methods = res["methods"]
    spaces = sorted({m.split(":")[0] for m in methods})
    fig, axes = plt.subplots(1, len(spaces), figsize=(5.2 * len(spaces), 4), squeeze=False)
    for ax, sp in zip(axes[0], spaces):
        for m in methods:
            if not m.startswith(sp + ":"):
                continue
            curve = best_so_far(npz[f"{m}/y"])
            mu, ci = mean_ci(curve)
            n = np.arange(1, mu.size + 1)
            ax.plot(n, mu, label=m.split(":")[1])
            ax.fill_between(n, mu - ci, mu + ci, alpha=0.15)
        ax.axvline(res.get("n_init", 10) + 0.5, color="gray", ls=":", lw=1, label="end of initial design")
        ax.set_title(f"{sp} search space")
        ax.set_xlabel("episodes n")
        ax.set_ylabel("best reward so far y_n^+ (mean, 95% CI)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Learning curves per ablation (all task variants and seeds)")
    fig.tight_layout()
    p = os.path.join(figdir, "learning_curves.png")
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p


def safety(res, npz, figdir):
    plt = _plt()
    methods = res["methods"]
    rows = []
    for m in methods:
        y = npz[f"{m}/y"]
        failed = npz[f"{m}/failed"]
        reasons = npz[f"{m}/failure_reason"]
        # episode j (>= 2) flies the gains of episode j - 1: a stuck search (it found no new safe candidate)
        repeated = np.all(np.diff(npz[f"{m}/X"], axis=1) == 0, axis=-1)
        rows.append(dict(method=m, mean_seen=mean_ci(y.mean(1)), worst_seen=mean_ci(y.min(1)),
                         failures=mean_ci(failed.sum(1)),
                         failures_initial_design=mean_ci((failed & (npz[f"{m}/obs_round"] == 0)).sum(1)),
                         failures_per_variant=per_variant(failed.sum(1), npz["cell_idx"], len(res["cells"]),
                                                          np.mean).tolist(),
                         # mean failures per run in episodes 1-10, 11-20, ...
                         failures_per_ten_episodes=[float(failed[:, i:i + 10].sum(1).mean())
                                                    for i in range(0, failed.shape[1], 10)],
                         repeated_gains_share=float(repeated.mean()),
                         # the same share in episodes 1-10, 11-20, ... (episode 1 repeats nothing)
                         repeated_gains_share_per_ten_episodes=[
                             float(np.concatenate([np.zeros((len(repeated), 1), bool), repeated], 1)[:, i:i + 10].mean())
                             for i in range(0, failed.shape[1], 10)],
                         reasons={FAILURE_NAMES[int(c)]: int(np.sum(reasons[failed] == c))
                                  for c in np.unique(reasons[failed])}))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    x = np.arange(len(rows))
    for ax, key, label in zip(axes, ("mean_seen", "worst_seen", "failures"),
                              ("mean reward of episodes tried", "worst reward seen",
                               "failed episodes per run")):
        mu = [r[key][0] for r in rows]
        ci = [r[key][1] for r in rows]
        ax.bar(x, mu, yerr=ci, capsize=3, color="tab:blue", alpha=0.75)
        ax.set_xticks(x)
        ax.set_xticklabels([r["method"] for r in rows], rotation=60, ha="right", fontsize=7)
        ax.set_ylabel(label + (" (count)" if key == "failures" else " (reward)"))
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle("Safety of the search (mean and 95% CI over runs)")
    fig.tight_layout()
    p = os.path.join(figdir, "safety.png")
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p, rows


def tracking_table(res, base, npz):
    """E_t of default, expert and each method's best gains per task variant (mean over seeds)."""
    cells = [tuple(c) for c in res["cells"]]
    cell_idx = npz["cell_idx"]
    table = []
    for i, (sh, s) in enumerate(cells):
        row = dict(shape=sh, surface=s, default=base["default"]["tracking_error_m"][i],
                   expert=base["expert"]["tracking_error_m"][i])
        for m in res["methods"]:
            et = np.asarray(res["best"][m]["tracking_error_m"])[cell_idx == i]
            row[m] = float(np.mean(et))
        main = res["methods"][0]
        row["ratio_default_over_" + main] = row["default"] / row[main]
        table.append(row)
    return table


def write_table(table, path_csv, path_md):
    keys = list(table[0])
    with open(path_csv, "w") as f:
        f.write(",".join(keys) + "\n")
        for r in table:
            f.write(",".join(str(r[k]) for k in keys) + "\n")
    with open(path_md, "w") as f:
        f.write("| " + " | ".join(keys) + " |\n|" + "---|" * len(keys) + "\n")
        for r in table:
            f.write("| " + " | ".join(f"{100 * r[k]:.2f}" if isinstance(r[k], float) and not k.startswith("ratio")
                                      else (f"{r[k]:.1f}x" if k.startswith("ratio") else str(r[k]))
                                      for k in keys) + " |\n")


def drawn_shapes(res, results_dir, figdir):
    base = np.load(os.path.join(results_dir, "baseline_traces.npz"))
    learned = np.load(os.path.join(results_dir, "learned_traces.npz"))
    cells = [tuple(c) for c in res["cells"]]
    panels, series = [], []
    shapes = sorted({c[0] for c in cells}, key=lambda s: ["circle", "square"].index(s))
    base_et = json.load(open(os.path.join(results_dir, "baselines.json")))["default"]["tracking_error_m"]
    lrn_et = res["reevaluated_main"]["tracking_error_m"]
    for sh in shapes:
        row = []
        for i, (csh, s) in enumerate(cells):
            if csh != sh:
                continue
            j = int(np.where((learned["cell_idx"] == i) & (learned["seed_idx"] == 0))[0][0])
            row.append(dict(title=f"{sh}, {surface_label(FRICTION_PRESETS[s])}",
                            surface=base["surface_pos"][i], tracing=base["tracing"][i],
                            tools=[("default", base["tool_pos"][i], base_et[i]),
                                   ("learned", learned["tool_pos"][j], lrn_et[j])]))
            if sh == shapes[0]:
                t = base["time_s"]
                series.append((f"default, {s}", t, base["contact_force_n"][i], base["tracing"][i]))
                series.append((f"learned, {s}", t, learned["contact_force_n"][j], learned["tracing"][j]))
        panels.append(row)
    p1 = plot_drawn_shapes(panels, os.path.join(figdir, "drawn_shapes.png"),
                           title=f"Default vs learned gains ({res['methods'][0]}, seed 0)")
    p2 = plot_contact_forces(series[:4] + series[-2:], os.path.join(figdir, "contact_forces.png"),
                             title=f"Normal contact force while tracing the {shapes[0]}")
    return p1, p2


def gain_bars(res, npz, figdir, method=None):
    """The best gains of `method` (default: the main one) per task variant, mean and 95% CI over
    seeds, in the gains' own units."""
    plt = _plt()
    method = method or res["methods"][0]
    space = search_space(method.split(":")[0])
    cells = [tuple(c) for c in res["cells"]]
    x = np.asarray(res["best"][method]["x"])
    cell_idx = npz["cell_idx"]
    shapes = sorted({c[0] for c in cells}, key=lambda s: ["circle", "square"].index(s))
    fig, axes = plt.subplots(len(shapes), 1, figsize=(max(6.0, 0.9 * space.dim + 2), 3.6 * len(shapes)),
                             squeeze=False)
    for ax, sh in zip(axes[:, 0], shapes):
        idx = [i for i, c in enumerate(cells) if c[0] == sh]
        width = 0.8 / len(idx)
        for k, i in enumerate(idx):
            mu, ci = mean_ci(x[cell_idx == i])
            ax.bar(np.arange(space.dim) + k * width, mu, width, yerr=ci, capsize=2,
                   label=surface_label(FRICTION_PRESETS[cells[i][1]]))
        ax.set_xticks(np.arange(space.dim) + 0.4 - width / 2)
        ax.set_xticklabels(space.names, fontsize=8)
        ax.set_ylabel("learned gain (source units)")
        ax.set_title(f"{sh}: best gains of {method} per surface")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7)
    fig.tight_layout()
    tag = "" if method == res["methods"][0] else "_" + method.replace(":", "_").replace("+", "_")
    p = os.path.join(figdir, f"learned_gains{tag}.png")
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p


def incumbent_error(npz, m):
    """(runs, n) E_t (m) of the best gains found after each episode, NaN while every episode failed."""
    y = np.where(npz[f"{m}/failed"], -np.inf, npz[f"{m}/y"])
    et = npz[f"{m}/tracking_error_m"].astype(float)
    best = best_so_far(y)
    idx = np.maximum.accumulate(np.where(y >= best, np.arange(y.shape[1]), 0), axis=1)
    out = np.take_along_axis(et, idx, axis=1)
    return np.where(np.isfinite(best), out, np.nan)


def incumbent_error_by_round(incumbent, rounds):
    """(runs, rounds + 1) E_t (m) of the best gains after each round: incumbent_error at each round's
    last episode; rounds: (runs, n) the round of each episode (0: initial design), the same in every run."""
    last = [int(np.max(np.where(rounds[0] <= r)[0])) for r in range(int(rounds.max()) + 1)]
    return incumbent[:, last]


def search_cost_lines(axes, label, failed, incumbent):
    """One method on the two episode panels: failed episodes so far per run (mean, 95 % interval;
    failed: (runs, n)) on axes[0], the mean E_t of the incumbent (incumbent_error, m) on axes[1].
    Returns (line colour, mean incumbent E_t in cm (n,))."""
    n = np.arange(1, failed.shape[1] + 1)
    mu, ci = mean_ci(np.cumsum(failed, axis=1))
    (line,) = axes[0].plot(n, mu, label=label)
    axes[0].fill_between(n, mu - ci, mu + ci, alpha=0.12, color=line.get_color())
    mu_e = np.nanmean(incumbent, axis=0) * 100
    axes[1].plot(n, mu_e, color=line.get_color(), label=label)
    return line.get_color(), mu_e


def log_cm_axis(ax):
    """A log y axis with plain tick labels (cm)."""
    from matplotlib.ticker import FormatStrFormatter

    ax.set_yscale("log")
    ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
    ax.yaxis.set_minor_formatter(FormatStrFormatter("%g"))


def style_search_cost_axes(axes):
    """Labels, grid, log E_t axis and legend of the two episode panels of `search_cost_lines`."""
    axes[0].set_ylabel("failed episodes so far per run (count)")
    axes[1].set_ylabel("E_t of the best gains so far (cm, mean over runs)")
    for ax in axes:
        ax.set_xlabel("episodes n")
        ax.grid(alpha=0.3)
    log_cm_axis(axes[1])
    axes[0].legend(fontsize=7)


def search_cost(res, npz, base, figdir):
    """Failed episodes per run (mean, 95% CI over runs), and the mean E_t of the incumbent gains
    over runs, against episodes and against rounds, per method; summary rows for the 12-D vs 4-D
    and fast-start checks."""
    plt = _plt()
    methods = res["methods"]
    incumbent = {m: incumbent_error(npz, m) for m in methods}
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.4))
    for m in methods:
        colour, mu_e = search_cost_lines(axes, m, npz[f"{m}/failed"], incumbent[m])
        rounds = npz[f"{m}/obs_round"].astype(int)  # the round of each episode (0: initial design)
        last = [int(np.max(np.where(rounds[0] <= r)[0])) for r in range(int(rounds.max()) + 1)]
        axes[2].plot(np.arange(len(last)), mu_e[last], color=colour, label=m)
    axes[2].set_ylabel("E_t of the best gains so far (cm, mean over runs)")
    axes[2].set_xlabel("rounds (0: initial design)")
    axes[2].grid(alpha=0.3)
    style_search_cost_axes(axes[:2])
    log_cm_axis(axes[2])
    fig.suptitle("Cost of the search: failed flights and tracking error, per method (all variants and seeds)")
    fig.tight_layout()
    p = os.path.join(figdir, "search_cost.png")
    fig.savefig(p, dpi=120)
    plt.close(fig)
    cell_idx = npz["cell_idx"]
    variants = len(res["cells"])
    summary = {}
    if base:  # fast start: does the incumbent after 10 episodes halve the default gains' E_t?
        half = 0.5 * np.asarray(base["default"]["tracking_error_m"], float)
        summary["fast_start_10_episodes"] = {
            m: dict(variants_halved=int(np.sum(per_variant(incumbent[m][:, 9], cell_idx, variants) <= half)),
                    variants=variants,
                    tracking_error_m=float(np.nanmean(incumbent[m][:, 9])),
                    tracking_error_m_per_variant=[float(v) for v in per_variant(incumbent[m][:, 9], cell_idx,
                                                                                variants)],
                    default_tracking_error_m=float(np.mean(base["default"]["tracking_error_m"])),
                    failures_per_run=float(np.mean(np.sum(npz[f"{m}/failed"][:, :10], axis=1))))
            for m in methods if incumbent[m].shape[1] >= 10}
    four = methods[0]
    final = {m: per_variant(res["best"][m]["tracking_error_m"], cell_idx, variants, np.mean) for m in methods}
    summary["vs_" + four + "_per_variant"] = {
        m: versus_per_variant(final[four], final[m]) for m in methods if m != four}
    return p, summary


def batch_plot(res_batch, res_prot, npz_prot, results_dir, figdir):
    """Best reward so far against episodes and rounds, and the E_t of the best gains so far against
    rounds (comparable across search spaces, which the reward's gains term is not), per variant.
    A partial result (`run --partial`: a phase cut short) draws the rounds it holds."""
    plt = _plt()
    partial = _partial_rounds(res_batch)
    bnpz = _batch_npz(results_dir, res_batch)
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.2))
    main = res_prot["methods"][0] if res_prot else None
    curves = []  # (label, y (R, n), round of each episode (R, n), incumbent E_t (R, n) or None)
    has_seq = any(v["q"] == 1 for v in res_batch["variants"])
    if main and main.startswith("4d") and not has_seq:
        pcells = [tuple(c) for c in res_prot["cells"]]
        bcells = [tuple(c) for c in res_batch["cells"]]
        sel = np.isin(npz_prot["cell_idx"], [pcells.index(c) for c in bcells if c in pcells])
        curves.append((f"{main.split(':')[0]}, q = 1 (sequential)", npz_prot[f"{main}/y"][sel], npz_prot[f"{main}/obs_round"][sel],
                       incumbent_error(npz_prot, main)[sel]))
    keyed = [("4d, q = 1 (sequential)" if v["q"] == 1 else f"4d, q = {v['q']}", f"q{v['q']}")
             for v in res_batch["variants"]]
    # the safe learner in lock-step with a 4-D variant (batch_safe_spaces)
    keyed += [(f"{v['space']} safe, q = {v['q']}", v["key"]) for v in res_batch.get("safe_variants", ())]
    for label, k in keyed:
        et = incumbent_error(bnpz, k) if f"{k}/failed" in bnpz and f"{k}/tracking_error_m" in bnpz else None
        curves.append((label, bnpz[f"{k}/y"], bnpz[f"{k}/obs_round"], et))
    for label, y, rounds, et in curves:
        mu, ci = mean_ci(best_so_far(y))
        n = np.arange(1, mu.size + 1)
        (line,) = axes[0].plot(n, mu, label=label)
        axes[0].fill_between(n, mu - ci, mu + ci, alpha=0.15, color=line.get_color())
        # best after each round
        r_max = int(rounds.max())
        per_round = np.stack([np.max(np.where(rounds <= r, y, -np.inf), axis=1) for r in range(r_max + 1)], 1)
        mu, ci = mean_ci(per_round)
        axes[1].errorbar(np.arange(r_max + 1), mu, yerr=ci, marker="o", ms=3, capsize=2, label=label,
                         color=line.get_color())
        if et is not None:
            axes[2].plot(np.arange(r_max + 1), 100 * np.nanmean(incumbent_error_by_round(et, rounds), axis=0),
                         marker="o", ms=3, label=label, color=line.get_color())
    from matplotlib.ticker import FormatStrFormatter, NullFormatter

    axes[0].set_xscale("log")
    axes[0].xaxis.set_major_formatter(FormatStrFormatter("%g"))
    axes[0].xaxis.set_minor_formatter(NullFormatter())  # labelled minor ticks overlap past 100 episodes
    axes[0].set_xlabel("episodes (log scale)")
    axes[1].set_xlabel("rounds (one MJX batch each; round 0 = initial design)")
    axes[2].set_xlabel("rounds (one MJX batch each; round 0 = initial design)")
    for ax in axes[:2]:
        ax.set_ylabel("best reward so far (mean, 95% CI)")
    axes[2].set_ylabel("E_t of the best gains so far (cm, mean over runs)")
    axes[1].set_title("reward includes a gains term: compare within a space", fontsize=9)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Batch BO: equal episodes (left) and equal rounds (middle, right)"
                 + (f", cut short: rounds 0..{partial[0]} of {partial[1]}" if partial else ""))
    fig.tight_layout()
    p = os.path.join(figdir, "batch_bo_partial.png" if partial else "batch_bo.png")
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p


def _batch_npz(results_dir, res_batch):
    """The per-episode arrays of a batch result: batch.npz, or batch.partial.npz for a partial one."""
    return np.load(os.path.join(results_dir, "batch.partial.npz" if _partial_rounds(res_batch) else "batch.npz"))


def _partial_rounds(res_batch):
    """(last round on disk, rounds of the phase) of a partial batch result, None for a finished one;
    with several q, the least advanced variant's."""
    rows = res_batch["variants"] + res_batch.get("safe_variants", [])
    if not rows or "rounds_done" not in rows[0]:
        return None
    row = min(rows, key=lambda v: v["rounds_done"] / v["rounds"])
    return row["rounds_done"], row["rounds"]


def robust_plot(res_rob, figdir, res_prot=None):
    """E_t of the one robust gain set per shape on each training friction and the unseen one
    (mean and 95 % interval over seeds), the default gains', and, where a protocol is given, its
    per-surface BO optimum (mean of its seeds) on the same shape and surface."""
    plt = _plt()
    ev = res_rob["evaluations"]
    order = np.argsort(ev[0]["frictions"])
    mus = np.asarray(ev[0]["frictions"])[order]
    per_surface = {}
    if res_prot and res_prot["methods"][0].startswith("4d"):
        et = np.asarray(res_prot["best"][res_prot["methods"][0]]["tracking_error_m"])
        runs = len(et) // len(res_prot["cells"])  # run_layout: cell-major, seeds within a cell
        for i, (sh, surf) in enumerate(res_prot["cells"]):
            per_surface.setdefault(sh, []).append((FRICTION_PRESETS[surf], et[i * runs:(i + 1) * runs].mean()))
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for k, sh in enumerate(sorted({e["shape"] for e in ev})):
        r = np.array([e["robust_tracking_error_m"] for e in ev if e["shape"] == sh])[:, order]
        d = np.array([e["default_tracking_error_m"] for e in ev if e["shape"] == sh])[:, order]
        mu, ci = mean_ci(r)
        c = f"C{2 * k}"
        ax.errorbar(mus, 100 * mu, yerr=100 * ci, marker="o", capsize=3, color=c,
                    label=f"{sh}: one robust gain set ({len(r)} seeds)")
        ax.plot(mus, 100 * d.mean(0), "x--", color=f"C{2 * k + 1}", label=f"{sh}: default gains")
        if sh in per_surface:
            m, e = zip(*sorted(per_surface[sh]))
            ax.plot(m, 100 * np.asarray(e), "s", mfc="none", color=c, ms=8,
                    label=f"{sh}: BO per surface ({res_prot['methods'][0]})")
    ax.axvline(res_rob["unseen_friction"], color="gray", ls=":", label="unseen mu")
    ax.set_xlabel("sliding friction mu")
    ax.set_ylabel("tracking error E_t (cm, log scale)")
    log_cm_axis(ax)
    ax.set_title("One gain set for all surfaces, tested on an unseen friction")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="center right")
    fig.tight_layout()
    p = os.path.join(figdir, "robust_gains.png")
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p


def _protocol_rows(res_prot, npz_prot, cells):
    """Per cell, the protocol's run rows of that cell (its main method must be 4-D, and every
    cell in it), or None."""
    if not res_prot or not res_prot["methods"][0].startswith("4d"):
        return None
    pcells = [tuple(c) for c in res_prot["cells"]]
    if any(tuple(c) not in pcells for c in cells):
        return None
    return [np.flatnonzero(np.asarray(npz_prot["cell_idx"]) == pcells.index(tuple(c))) for c in cells]


def gradient_incumbent_ratio(res_method):
    """(cells, episodes) E_t of the best iterate so far over the default gains' E_t (the first
    iterate), per episode of a gradient method (a step costs episodes_per_step episodes; a failed
    iterate is never the best); None for a result that kept no E_t."""
    if "tracking_error_m" not in res_method:
        return None
    y = np.where(res_method["failed"], -np.inf, np.asarray(res_method["rewards"], float))
    et = np.asarray(res_method["tracking_error_m"], float)
    best = np.maximum.accumulate(y, axis=1)
    idx = np.maximum.accumulate(np.where(y >= best, np.arange(y.shape[1]), 0), axis=1)
    ratio = np.where(np.isfinite(best), np.take_along_axis(et, idx, axis=1), np.nan) / et[:, :1]
    return np.repeat(ratio, res_method["episodes_per_step"], axis=1)


def per_cell(values, res_grad):
    """Mean over each cell's runs of a (runs, ...) array of a gradient result: (cells, ...). A result
    of one run per cell (written before gradient_seeds, without cell_idx) is returned as is."""
    values = np.asarray(values, float)
    cell_idx = res_grad.get("cell_idx")
    if cell_idx is None:
        return values
    cell_idx = np.asarray(cell_idx)
    return np.stack([np.nanmean(values[cell_idx == c], axis=0) for c in range(len(res_grad["cells"]))])


def gradient_plot(res_grad, res_prot, npz_prot, figdir):
    """Left: the best reward so far against episodes (gradient ascent, the hybrid, and the
    protocol's BO where given). Middle: E_t of each method's last iterate per cell, next to the BO
    protocol's best gains (the seed the hybrid starts from, and the mean over its seeds). Right,
    where the methods kept their E_t: the fast start, the best E_t so far over the defaults' per
    cell against episodes, with the protocol's BO (mean of its seeds)."""
    plt = _plt()
    methods = [m for m in ("smoothed", "exact") if m in res_grad]
    ratios = {m: gradient_incumbent_ratio(res_grad[m]) for m in methods}
    ratios = {m: per_cell(r, res_grad) for m, r in ratios.items() if r is not None}  # a line a task
    panels = 3 if ratios else 2
    fig, axes = plt.subplots(1, panels, figsize=(6 * panels, 4.4))
    ax, ax_et = axes[0], axes[1]
    rows = _protocol_rows(res_prot, npz_prot, res_grad["cells"])
    for name in methods:
        r = np.asarray(res_grad[name]["rewards"])
        eps = res_grad[name]["episodes_per_step"] * np.arange(1, r.shape[1] + 1)
        mu, ci = mean_ci(np.maximum.accumulate(r, axis=1))
        ax.plot(eps, mu, marker=".", label=f"gradient ascent, {name}")
        ax.fill_between(eps, mu - ci, mu + ci, alpha=0.15)
    if "hybrid" in res_grad:
        r = np.asarray(res_grad["hybrid"]["rewards"])
        start = np.asarray(res_grad["hybrid"]["start_reward"])
        best = np.maximum(np.maximum.accumulate(r, axis=1), start[:, None])
        h = res_grad["hybrid"]  # results written before these two fields: the 50-episode protocol, 2 pairs
        n0, per = h.get("start_episodes", 50), h.get("episodes_per_step", 5)
        eps = n0 + per * np.arange(1, r.shape[1] + 1)
        ax.plot(eps, best.mean(0), marker=".", label=f"BO ({n0} episodes) + smoothed polishing")
    if res_prot is None and os.path.exists(os.path.join(os.path.dirname(figdir), "batch.npz")):
        bnpz = np.load(os.path.join(os.path.dirname(figdir), "batch.npz"))
        if "q1/y" in bnpz:
            y = best_so_far(bnpz["q1/y"])
            ax.plot(np.arange(1, y.shape[1] + 1), y.mean(0), "k-", label="BO 4d local+logistic (q = 1)")
    if rows is not None:
        y = best_so_far(npz_prot[f"{res_prot['methods'][0]}/y"][np.concatenate(rows)])
        ax.plot(np.arange(1, y.shape[1] + 1), y.mean(0), "k-", label=f"BO {res_prot['methods'][0]}")
    ax.set_xlabel("episodes")
    ax.set_ylabel("best reward so far")
    ax.set_title("Gradient-based tuning against BO")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    cells = [f"{sh}\n{surf}" for sh, surf in res_grad["cells"]]
    seeds = len(set(res_grad.get("seed_idx", [0])))
    runs = "" if seeds == 1 else f" (mean of {seeds} seeds)"
    bars = {f"{name}, last iterate{runs}": 100 * per_cell(v["tracking_error_m"], res_grad)
            for name, v in res_grad["final"].items()}
    if rows is not None:
        best = np.asarray(res_prot["best"][res_prot["methods"][0]]["tracking_error_m"])
        bars[f"BO {res_prot['methods'][0]}, seed 0"] = 100 * np.array([best[r[0]] for r in rows])
        bars[f"BO, mean of {len(rows[0])} seeds"] = 100 * np.array([best[r].mean() for r in rows])
    width = 0.8 / max(len(bars), 1)
    for k, (label, v) in enumerate(bars.items()):
        ax_et.bar(np.arange(len(cells)) + (k - (len(bars) - 1) / 2) * width, v, width, label=label)
    ax_et.set_xticks(np.arange(len(cells)), cells, fontsize=7 if len(cells) > 4 else 8)
    ax_et.set_ylabel("tracking error E_t (cm)")
    ax_et.set_title("E_t of the tuned gains, per task")
    ax_et.grid(alpha=0.3, axis="y")
    ax_et.legend(fontsize=7)
    if ratios:
        ax_fs = axes[2]
        for k, (name, r) in enumerate(ratios.items()):
            n = np.arange(1, r.shape[1] + 1)
            for i in range(r.shape[0]):
                ax_fs.plot(n, r[i], color=f"C{k}", alpha=0.5, lw=1, label=f"{name} (one line a task)" if i == 0 else None)
        if rows is not None:
            m = res_prot["methods"][0]
            inc = incumbent_error(npz_prot, m)  # over its own first episode, the default gains
            r = np.stack([np.nanmean(inc[rr] / inc[rr][:, :1], axis=0) for rr in rows])
            for i in range(r.shape[0]):
                ax_fs.plot(np.arange(1, r.shape[1] + 1), r[i], "k-", alpha=0.4, lw=1,
                           label=f"BO {m}, mean of seeds" if i == 0 else None)
        ax_fs.axhline(0.5, color="gray", ls="--", lw=1, label="half the default E_t")
        ax_fs.axvline(10, color="gray", ls=":", lw=1, label="10 episodes")
        ax_fs.set_xlim(0.5, 30.5)
        ax_fs.set_xlabel("episodes")
        ax_fs.set_ylabel("best E_t so far / default gains' E_t")
        ax_fs.set_title("Fast start")
        ax_fs.grid(alpha=0.3)
        ax_fs.legend(fontsize=7)
    fig.tight_layout()
    p = os.path.join(figdir, "gradient_baselines.png")
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p


def cmaes_plot(res_es, npz_es, res_prot, npz_prot, figdir):
    """Best reward so far against episodes and against rounds: each CMA-ES variant beside the
    protocol's BO methods of the same space (when the protocol ran on the same runs)."""
    plt = _plt()
    spaces = list(dict.fromkeys(v["space"] for v in res_es["variants"]))  # the config's order
    fig, axes = plt.subplots(2, len(spaces), figsize=(5.4 * len(spaces), 7.6), squeeze=False)
    for col, sp in enumerate(spaces):
        curves = [(v["name"].split(":")[1], best_so_far(npz_es[f"{v['name']}/y"]), v["popsize"])
                  for v in res_es["variants"] if v["space"] == sp]
        if res_prot is not None:
            curves += [(m.split(":")[1] + " (BO)", best_so_far(npz_prot[f"{m}/y"]), None)
                       for m in res_prot["methods"] if m.startswith(sp + ":") and not m.endswith("random")]
        for label, curve, popsize in curves:
            mu, ci = mean_ci(curve)
            n = np.arange(1, mu.size + 1)
            ax = axes[0, col]
            ax.plot(n, mu, label=label)
            ax.fill_between(n, mu - ci, mu + ci, alpha=0.12)
            # rounds: CMA-ES evaluates popsize episodes a round; the protocol's BO its initial
            # design in round 0, then one episode a round
            n_init = res_prot.get("n_init", 10) if res_prot else 10
            ends = (np.arange(popsize, mu.size + 1, popsize) if popsize else
                    np.concatenate([[n_init], np.arange(n_init + 1, mu.size + 1)]))
            rounds = np.arange(1, ends.size + 1) if popsize else np.arange(ends.size)
            axes[1, col].plot(rounds, mu[ends - 1], label=label)
        axes[0, col].set_xscale("log")  # CMA-ES's equal-rounds runs try 10x more episodes
        for row, xlabel in enumerate(("episodes n (log scale)", "rounds")):
            ax = axes[row, col]
            ax.set_title(f"{sp} search space")
            ax.set_xlabel(xlabel)
            ax.set_ylabel("best reward so far (mean, 95% CI)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle("CMA-ES baseline against BO (all task variants and seeds)")
    fig.tight_layout()
    p = os.path.join(figdir, "cmaes.png")
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--results", required=True)
    ap.add_argument("--reference-protocol", metavar="DIR",
                    help="a study folder whose protocol (protocol.json, protocol.npz) the batch and gradient "
                         "figures draw as the sequential BO line, for phases run in a folder of their own")
    args = ap.parse_args(argv)
    d = args.results
    figdir = os.path.join(d, "figures")
    os.makedirs(figdir, exist_ok=True)
    base = _load(os.path.join(d, "baselines.json"))
    prot = _load(os.path.join(d, "protocol.json"))
    summary = dict(figures=[])
    if prot and not os.path.exists(os.path.join(d, "protocol.npz")):
        # a protocol.json alone is a study's result copied in as the gradient phase's hybrid start
        # (run.py's _bo_starts), not a protocol run here: no protocol figures
        print(f"note: {d} has protocol.json without protocol.npz (a summary folder, or a start borrowed "
              "for the hybrid): no protocol figures (--reference-protocol draws a protocol's BO curve)")
        prot = None
    npz = np.load(os.path.join(d, "protocol.npz")) if prot else None
    ref_prot, ref_npz = prot, npz  # the sequential BO that the batch and gradient figures draw
    if args.reference_protocol:
        ref_prot = _load(os.path.join(args.reference_protocol, "protocol.json"))
        if ref_prot is None or not os.path.exists(os.path.join(args.reference_protocol, "protocol.npz")):
            raise SystemExit(f"--reference-protocol: {args.reference_protocol} has no protocol.json and protocol.npz")
        ref_npz = np.load(os.path.join(args.reference_protocol, "protocol.npz"))
    if prot:
        summary["figures"].append(learning_curves(prot, npz, figdir))
        p, rows = safety(prot, npz, figdir)
        summary["figures"].append(p)
        summary["safety"] = [dict(method=r["method"], mean_seen=list(map(float, r["mean_seen"])),
                                  worst_seen=list(map(float, r["worst_seen"])),
                                  failures=list(map(float, r["failures"])),
                                  failures_initial_design=list(map(float, r["failures_initial_design"])),
                                  failures_per_variant=r["failures_per_variant"],
                                  failures_per_ten_episodes=r["failures_per_ten_episodes"],
                                  repeated_gains_share=r["repeated_gains_share"],
                                  repeated_gains_share_per_ten_episodes=r["repeated_gains_share_per_ten_episodes"],
                                  reasons=r["reasons"])
                             for r in rows]
        summary["figures"].extend(drawn_shapes(prot, d, figdir))
        summary["figures"].append(gain_bars(prot, npz, figdir))
        for m in prot["methods"][1:]:  # the learned 12 gains per surface
            if search_space(m.split(":")[0]).dim == 12:
                summary["figures"].append(gain_bars(prot, npz, figdir, m))
        p, cost = search_cost(prot, npz, base, figdir)
        summary["figures"].append(p)
        summary.update(cost)
        if base:
            table = tracking_table(prot, base, npz)
            write_table(table, os.path.join(d, "tracking_error_table.csv"),
                        os.path.join(d, "tracking_error_table.md"))
            summary["tracking_error_table"] = table
        summary["best_tracking_error_m"] = {  # E_t of each method's best gains: mean, 95% CI over runs
            m: list(map(float, mean_ci(b["tracking_error_m"]))) for m, b in prot["best"].items()}
        summary["timing"] = {k: prot[k] for k in ("compile_s", "run_s", "num_runs", "run_s_per_learning_run")}
        summary["cross_surface_tracking_error_m"] = prot["cross_surface_tracking_error_m"]
        # ablation differences: final best reward, paired over runs, against the first method
        finals = {m: best_so_far(npz[f"{m}/y"])[:, -1] for m in prot["methods"]}
        summary["final_best_reward"] = {m: list(map(float, mean_ci(v))) for m, v in finals.items()}
        ref = prot["methods"][0]
        summary["paired_difference_vs_" + ref] = paired_vs(finals, ref, higher_is_better=True)
        # issue 13's safety check: E_t at each method's best against the first method's; rewards
        # do not compare across spaces (the gains term), E_t does
        best_et = {m: b["tracking_error_m"] for m, b in prot["best"].items()}
        summary["paired_tracking_error_vs_" + ref] = paired_vs(best_et, ref, higher_is_better=False)
    bat = _load(os.path.join(d, "batch.json")) or _load(os.path.join(d, "batch.partial.json"))
    if bat:
        summary["figures"].append(batch_plot(bat, ref_prot, ref_npz, d, figdir))
        rows = [(f"4d:q{v['q']}", v) for v in bat["variants"]]
        rows += [(v["method"], v) for v in bat.get("safe_variants", ())]

        def ci(a):
            return list(map(float, mean_ci(np.asarray(a, float))))

        partial = _partial_rounds(bat)
        bnpz = _batch_npz(d, bat)
        bnpz_cells = bnpz["cell_idx"]

        def by_round(v):  # the figure's right panel: mean E_t of the best gains after each round
            k = v.get("key", f"q{v['q']}")
            if f"{k}/tracking_error_m" not in bnpz:
                return {}
            et = incumbent_error_by_round(incumbent_error(bnpz, k), bnpz[f"{k}/obs_round"])
            return dict(best_tracking_error_m_by_round=np.nanmean(et, axis=0).tolist())

        summary["batch"] = {name: dict(q=v["q"], rounds=v["rounds"], episodes=v["budget"],
                                       **by_round(v),
                                       best_tracking_error_m=ci(v["best_tracking_error_m"]),
                                       best_tracking_error_m_per_variant=per_variant(
                                           v["best_tracking_error_m"], bnpz_cells, len(bat["cells"])).tolist(),
                                       failures_per_run=ci(v["failures"]),
                                       **{k: v[k] for k in ("rounds_done", "episodes_done") if k in v})
                            for name, v in rows}
        # equal rounds: each safe variant's E_t at its best against the 4-D variant it ran in
        # lock-step with (same q), paired over runs
        four = {v["q"]: v["best_tracking_error_m"] for v in bat["variants"]}
        summary["batch_paired_tracking_error_vs_4d"] = {
            v["method"]: paired_vs({"4d": four[v["q"]], v["method"]: v["best_tracking_error_m"]}, "4d",
                                   higher_is_better=False)[v["method"]]
            for v in bat.get("safe_variants", ())}
        summary["batch_versus_4d_per_variant"] = {  # for issue 13's target: at or below on >= 7 of 8, equal rounds
            v["method"]: versus_per_variant(per_variant(four[v["q"]], bnpz_cells, len(bat["cells"])),
                                            per_variant(v["best_tracking_error_m"], bnpz_cells, len(bat["cells"])))
            for v in bat.get("safe_variants", ())}
        if partial:
            summary["batch_partial"] = dict(rounds_done=partial[0], rounds=partial[1])
    rob = _load(os.path.join(d, "robust.json"))
    if rob:
        summary["figures"].append(robust_plot(rob, figdir, ref_prot))
    grad = _load(os.path.join(d, "gradient.json"))
    if grad:
        summary["figures"].append(gradient_plot(grad, ref_prot, ref_npz, figdir))
        summary["gradient_final"] = grad["final"]
    es = _load(os.path.join(d, "cmaes.json"))
    if es:
        summary["figures"].append(cmaes_plot(es, np.load(os.path.join(d, "cmaes.npz")), prot, npz, figdir))
        def es_row(v):
            et = np.asarray(v["best_tracking_error_m"], float)  # NaN: a run whose every episode failed
            ok = np.isfinite(et)
            return dict(episodes=v["episodes"], rounds=v["rounds"], runs=int(et.size),
                        runs_with_an_unfailed_episode=int(ok.sum()),
                        best_tracking_error_m=list(map(float, mean_ci(et[ok]))) if ok.any() else None,
                        failures_per_run=list(map(float, mean_ci(v["failures"]))))

        summary["cmaes"] = {v["name"]: es_row(v) for v in es["variants"]}
    summary["physics"] = physics_label(_load(os.path.join(d, "config.json")))
    for p in summary["figures"]:  # every figure says which physics made it
        add_footer(p, summary["physics"])
    with open(os.path.join(d, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    for p in summary["figures"]:
        print("wrote", p)
    print("wrote", os.path.join(d, "summary.json"))


if __name__ == "__main__":
    main()
