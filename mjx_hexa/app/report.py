"""`report.html`: one self-contained page (inline SVG and CSS, no script, no network) of a learn run
or a hexarotor study, which reloads itself while the run is live.

A run is live while it has no result (learn: result.json; study: progress.json not finished); the
page then carries `<meta http-equiv="refresh">`, so a browser tab on the file follows the run.
"""

from __future__ import annotations

import html
import json
import os
import platform
import time

import numpy as np

from ..sim.failure import FAILURE_NAMES
from ..sim.gains import GAIN_NAMES, search_space
from ..sim.model import HexaParams
from ..sim.rewards import FAILURE_REWARD
from . import config as cfgm
from . import figures
from .export import UNITS, best_of, controller_of, physical_gains
from .rundir import STUDY_PROGRESS, LearnRun, Study, read_run

REPORT_NAME = "report.html"
DEFAULT_REFRESH_S = 5

_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Helvetica,Arial,sans-serif;margin:24px auto;
max-width:1100px;color:#1d1d1f;background:#fff;padding:0 16px}
h1{font-size:22px;margin:0 0 4px}h2{font-size:17px;margin:28px 0 8px;border-bottom:1px solid #ddd}
.status{display:inline-block;padding:2px 10px;border-radius:10px;font-size:13px;color:#fff}
.live{background:#d35400}.done{background:#27ae60}
.kpi{display:flex;flex-wrap:wrap;gap:12px;margin:12px 0}.kpi div{border:1px solid #ddd;
border-radius:6px;padding:6px 12px}.kpi b{display:block;font-size:19px}
table{border-collapse:collapse;font-size:13px;margin:6px 0}td,th{border:1px solid #ddd;
padding:3px 8px;text-align:right}th{background:#f4f4f4}td.l,th.l{text-align:left}
svg.plot{max-width:100%;height:auto;display:block}figure{margin:8px 0}
figcaption{font-size:12px;color:#555}pre{background:#f7f7f7;padding:8px;font-size:12px;
overflow-x:auto}.note{color:#666;font-size:13px}
"""


def _e(x) -> str:
    return html.escape(str(x))


def _num(v, fmt="{:.4g}") -> str:
    return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else fmt.format(v)


def _table(header, rows, left=1) -> str:
    """An HTML table; the first `left` columns are left-aligned (labels), the rest numbers."""
    def cell(tag, i, c):
        return f'<{tag} class="l">{_e(c)}</{tag}>' if i < left else f"<{tag}>{_e(c)}</{tag}>"

    th = "".join(cell("th", i, h) for i, h in enumerate(header))
    body = "".join("<tr>" + "".join(cell("td", i, c) for i, c in enumerate(r)) + "</tr>" for r in rows)
    return f"<table><tr>{th}</tr>{body}</table>"


def _figure(svg: str, fig_id: str, caption: str) -> str:
    return f'<figure id="{fig_id}">{svg}<figcaption>{_e(caption)}</figcaption></figure>'


def _page(title, status_live, refresh_s, body) -> str:
    meta = (f'<meta http-equiv="refresh" content="{int(refresh_s)}">' if status_live else "")
    badge = (f'<span class="status live" id="status">running; this page reloads every '
             f'{int(refresh_s)} s</span>' if status_live
             else '<span class="status done" id="status">finished</span>')
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">{meta}'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f'<title>{_e(title)}</title><style>{_CSS}</style></head>'
            f'<body><h1>{_e(title)}</h1>{badge}'
            f'<p class="note">Written {_e(time.strftime("%Y-%m-%d %H:%M:%S"))} by <code>mjx-hexa '
            f'report</code>; self-contained (inline SVG, no scripts, no network).</p>'
            f'{body}</body></html>\n')


def _learned_names(space) -> set:
    """Names of the 12 gains a search space sets (ties included)."""
    return {GAIN_NAMES[c] for cols in space.columns for c in cols}


def _gains_tables(gains, ctrl, learned: set) -> str:
    phys = physical_gains(gains, ctrl["mass_kg"], ctrl["inertia_kgm2"],
                          ctrl.get("parameterisation", "source"))
    rows = [(n, "learned" if n in learned else "fixed", f"{g:.4g}", f"{phys[n]:.4g}", UNITS[n[:2]])
            for n, g in zip(GAIN_NAMES, gains)]
    j = ", ".join(f"{v:.5g}" for v in ctrl["inertia_kgm2"])
    return (_table(["gain", "", f"value ({ctrl.get('parameterisation', 'source')} parameterisation)",
                    "physical", "unit"], rows, left=2)
            + f'<p class="note">Physical = value / controller mass (Kt, Kv: m = '
              f'{ctrl["mass_kg"]:.4g} kg) or / inertia diagonal (Kr, Kw: J = [{j}] kg m^2), as '
              '<code>mjx_hexa.sim.gains.to_physical</code>; <code>mjx-hexa export</code> writes them '
              'for the real controller.</p>')


def _machine(device: dict | None) -> str:
    d = dict(device or {})
    d.setdefault("report_written_on", f"{platform.node()} ({platform.platform()})")
    return _table(["field", "value"], [(k, v) for k, v in d.items()])


# --------------------------------------------------------------------------- learn run
def _learn_body(run: LearnRun) -> str:
    cfg = run.config
    lc = cfg["learn"]
    recs = run.records
    n = len(recs)
    ok = [r for r in recs if not r["failed"] and r["reward"] is not None]
    idx = np.array([r["index"] for r in ok])
    rew = np.array([r["reward"] for r in ok], float)
    best_line = np.maximum.accumulate(rew) if len(rew) else rew
    fails = {}
    for r in recs:
        if r["failed"] or r["reward"] is None:
            fails.setdefault(r["failure_reason"], []).append(r["index"])
    parts = []
    best = best_of(run) if ok else None
    ctrl, ctrl_src = controller_of(run)
    et = best["metrics"]["tracking_error_m"] if best else None
    kpi = [("evaluations", f'<span id="n-evals">{n}</span> / {lc["budget"]}'),
           ("failures", f'<span id="n-failures">{n - len(ok)}</span>'),
           ("best reward", f'{best["reward"]:.4f}' if best else "-"),
           ("best E_t", f"{100 * et:.2f} cm" if et is not None else "-"),
           ("round", str(recs[-1]["round"]) if recs else "-")]
    parts.append('<div class="kpi">' + "".join(f"<div>{_e(k)}<b>{v}</b></div>" for k, v in kpi)
                 + "</div>")
    t = cfg["task"]
    parts.append(f'<p>Task: {_e(t["shape"])} on {_e(t["surface"])} ({_e(t["preset"])} preset); '
                 f'learning {_e(", ".join(run.header.get("gain_names_learned", [])))} '
                 f'({_e(lc["space"])}), {_e(lc["acquisition"])} with the {_e(lc["optimizer"])} '
                 f'optimiser, seed {_e(cfg["run"]["seed"])}.</p>')

    parts.append("<h2>Learning curve</h2>")
    if recs:
        svg = figures.learning_curve(
            [dict(label="every episode", x=idx, y=rew, style="points"),
             dict(label="best so far", x=idx, y=best_line, style="step", color="tab:green")],
            failures=sorted(fails.items()), title=f"Reward of {n} evaluations")
        parts.append(_figure(svg, "fig-learning-curve",
                             "Reward of every evaluation (dots), the best so far (line); failed "
                             "episodes are the triangles on the bottom edge, by failure reason."))
    else:
        parts.append('<p class="note" id="waiting">No evaluation finished yet (the first one '
                     'includes compiling the simulator).</p>')

    parts.append("<h2>Best gains on the wall</h2>")
    bt = run.best_trace
    if bt is not None:
        panel = dict(title=f"{t['shape']}, {t['surface']}", surface=bt["surface_pos"],
                     tracing=bt["tracing"], tools=[(f"best gains (evaluation {int(bt['evaluation'])})",
                                                    bt["tool_pos"], float(bt["tracking_error_m"]))])
        parts.append(_figure(figures.drawn_shape([panel]), "fig-drawn-shape",
                             "The recorded episode of the best gains: where the tool tip went "
                             "against the commanded path (dashed)."))
        parts.append(_figure(figures.contact_force(
            [("best gains", bt["time_s"], bt["contact_force_n"], bt["tracing"])]),
            "fig-contact-force", "Normal force of the solver on the tip (unfiltered); grey: "
            "the scored trace window."))
    else:
        parts.append('<p class="note">The episode of the best gains is recorded when the run '
                     'finishes (best_trace.npz).</p>')

    parts.append("<h2>Gains tried</h2>")
    if recs:
        names = run.header.get("gain_names_learned", [])
        x = np.array([r["x"] for r in recs], float)
        y = np.array([np.nan if r["reward"] is None else r["reward"] for r in recs], float)
        failed = np.array([bool(r["failed"]) for r in recs])
        b = lc["bounds"] or [0.01, 50.0]
        parts.append(_figure(figures.parallel_coordinates(
            x, names, np.full(len(names), b[0]), np.full(len(names), b[1]), y, failed,
            best=best["index"] if best else None), "fig-gains-tried",
            "Every evaluated point over the learned gains, each axis spanning the search bounds; "
            "colour = reward, red dashed = failed, black = best."))

    parts.append("<h2>Best gains</h2>")
    if best:
        parts.append(f'<p>Evaluation {best["index"]} (round {best["round"]}), reward '
                     f'{best["reward"]:.4f}, E_t = {100 * et:.2f} cm. Controller model from '
                     f'{_e(ctrl_src)}.</p>')
        parts.append(_gains_tables(best["gains"], ctrl, _learned_names(search_space(lc["space"]))))
    parts.append("<h2>Resolved config</h2><pre>" + _e(cfgm.to_toml(cfg)) + "</pre>")
    parts.append("<h2>Machine</h2>" + _machine(run.header.get("device")))
    if run.result:
        parts.append(f'<p class="note">Run time {run.result["wall_s"]:.1f} s'
                     + (f', {run.result["resumed_from"]} evaluations from the log (resumed)'
                        if run.result.get("resumed_from") else "") + ".</p>")
    return "".join(parts)


# --------------------------------------------------------------------------- study
def _reason_name(code) -> str:
    return FAILURE_NAMES.get(int(code), f"code{int(code)}")


def _study_curves(st: Study):
    """(series, failures, caption) of the study's learning curves from its NPZ histories."""
    series, failures = [], []
    prot = st.arrays.get("protocol")
    if prot is not None:
        methods = st.phases.get("protocol", {}).get("methods") or sorted(
            {k.split("/")[0] for k in prot})
        for m in methods:
            y = np.asarray(prot[f"{m}/y"], float)
            bsf = np.maximum.accumulate(np.where(prot[f"{m}/failed"], -np.inf, y), axis=1)
            med = np.median(np.where(np.isfinite(bsf), bsf, np.nan), axis=0)
            series.append(dict(label=f"{m}: median best so far", x=np.arange(y.shape[1]), y=med,
                               style="step"))
        m0 = methods[0]
        y0, f0, r0 = prot[f"{m0}/y"][0], prot[f"{m0}/failed"][0], prot[f"{m0}/failure_reason"][0]
        keep = ~f0
        series.append(dict(label=f"{m0}, run 0: every episode", x=np.arange(len(y0))[keep],
                           y=y0[keep], style="points", color="0.5"))
        for code in sorted(set(r0[f0].tolist())):
            failures.append((_reason_name(code), np.where(f0 & (r0 == code))[0]))
        return series, failures, ("Median over runs of the best reward so far per method, and "
                                  f"every episode of {m0}'s first run (failures on the bottom edge).")
    bat = st.arrays.get("batch")
    if bat is not None:
        for q in sorted({int(k.split("/")[0][1:]) for k in bat if k.startswith("q")}):
            y = np.asarray(bat[f"q{q}/y"], float)
            # folders written before batch.npz held the flags: a failed episode scored FAILURE_REWARD
            fail = np.asarray(bat[f"q{q}/failed"]) if f"q{q}/failed" in bat else y <= FAILURE_REWARD + 1e-6
            bsf = np.maximum.accumulate(np.where(fail, -np.inf, y), axis=1)
            series.append(dict(label=f"batch q = {q}: median best so far", x=np.arange(y.shape[1]),
                               y=np.median(np.where(np.isfinite(bsf), bsf, np.nan), axis=0),
                               style="step"))
            failures.append((f"q{q} (failure reward)", np.where(fail.any(0))[0]))
        return series, failures, "Median over runs of the best reward so far, per batch size."
    grad = st.phases.get("gradient")
    if grad:
        for name in ("smoothed", "exact"):
            if name in grad:
                r = np.asarray(grad[name]["rewards"], float)
                series.append(dict(label=f"gradient ({name}), mean over cells",
                                   x=np.arange(r.shape[1]), y=r.mean(0)))
        return series, failures, "Gradient-ascent phase: mean reward per step (no NPZ histories here)."
    return [], [], ""


def _study_traces(st: Study):
    base, learned = st.arrays.get("baseline_traces"), st.arrays.get("learned_traces")
    cells = (st.phases.get("baselines") or st.phases.get("protocol") or {}).get("cells")
    if base is None and learned is None:
        return None
    src = base if base is not None else learned
    n_cells = len(cells) if cells else 1
    panels, forces = [], []
    bj = st.phases.get("baselines")
    lj = (st.phases.get("protocol") or {}).get("reevaluated_main")
    for c in range(min(n_cells, 4)):
        tools = []
        if base is not None:
            for k, label in enumerate(("default", "expert")):
                i = k * n_cells + c
                et = bj[label]["tracking_error_m"][c] if bj else _traced_error(base, i)
                tools.append((label, base["tool_pos"][i], et))
        if learned is not None:
            runs = np.where(learned["cell_idx"] == c)[0]
            if len(runs):
                r = int(runs[0])
                et = lj["tracking_error_m"][r] if lj else _traced_error(learned, r)
                tools.append(("learned", learned["tool_pos"][r], et))
        title = " / ".join(cells[c]) if cells else f"cell {c}"
        panels.append(dict(title=title, surface=src["surface_pos"][c if base is not None else 0],
                           tracing=src["tracing"][c if base is not None else 0], tools=tools))
    t = src["time_s"]
    if base is not None:
        forces += [(lab, t, base["contact_force_n"][k * n_cells], base["tracing"][k * n_cells])
                   for k, lab in enumerate(("default", "expert"))]
    if learned is not None:
        forces.append(("learned", t, learned["contact_force_n"][0], learned["tracing"][0]))
    return panels, forces


def _traced_error(arr, i) -> float:
    """E_t of a recorded (downsampled) episode, where the phase JSON does not have it."""
    tr = np.asarray(arr["tracing"][i], bool)
    e = arr["surface_pos"][i][tr] - arr["tool_pos"][i][tr]
    return float(np.sum(np.sqrt(np.mean(e**2, axis=0)))) if tr.any() else float("nan")


def _run_labels(cells, n_runs):
    """A label per run: the study's runs are its cells x seeds, seed fastest."""
    seeds = max(1, n_runs // max(len(cells), 1))
    return [list(c) + ([f"seed {k}"] if seeds > 1 else []) for c in cells for k in range(seeds)]


def _study_best(st: Study):
    """(method or variant, its SearchSpace, run labels, best learned x per run (R, d), reward (R,),
    E_t (R,)) of the protocol's main method, else of the batch phase's first variant (4-D)."""
    prot = st.phases.get("protocol")
    if prot:
        m = prot["methods"][0]
        b = prot["best"][m]
        return (m, search_space(m.split(":")[0]), _run_labels(prot["cells"], len(b["reward"])),
                np.asarray(b["x"]), np.asarray(b["reward"]), np.asarray(b["tracking_error_m"]))
    bat = st.phases.get("batch")
    if bat and bat.get("variants"):
        v = bat["variants"][0]
        return (f"batch q = {v['q']}", search_space("4d"),
                _run_labels(bat["cells"], len(v["best_reward"])), np.asarray(v["best_x"]),
                np.asarray(v["best_reward"]), np.asarray(v["best_tracking_error_m"]))
    return None


def _study_body(st: Study) -> str:
    c = st.config
    parts = []
    pr = st.progress or {}
    done = [p for p in st.phases]
    kpi = [("phases finished", f'<span id="n-phases">{len(done)}</span>'),
           ("current phase", _e(pr.get("phase") or "-") if not st.finished else "-"),
           ("round", f'<span id="study-round">{pr.get("round", "-")}</span> / {pr.get("rounds", "-")}'
            if not st.finished else "-"),
           ("cells", str(len(c["shapes"]) * len(c["surfaces"]))), ("seeds", str(c["seeds"])),
           ("budget per run", str(c["budget"]))]
    parts.append('<div class="kpi">' + "".join(f"<div>{_e(k)}<b>{v}</b></div>" for k, v in kpi)
                 + "</div>")
    parts.append(f'<p>Study <b>{_e(c["name"])}</b>: {_e(c["preset"])} task, shapes '
                 f'{_e(", ".join(c["shapes"]))}, surfaces {_e(", ".join(c["surfaces"]))}; phases '
                 f'finished: {_e(", ".join(done) or "none yet")}.</p>')

    parts.append("<h2>Learning curves</h2>")
    series, failures, caption = _study_curves(st)
    if series:
        parts.append(_figure(figures.learning_curve(series, failures, title="Learning curves",
                                                    xlabel="episode of a run"),
                             "fig-learning-curve", caption))
    else:
        parts.append('<p class="note">No learning history yet.</p>')

    tr = _study_traces(st)
    parts.append("<h2>Drawn shapes on the wall</h2>")
    if tr:
        panels, forces = tr
        parts.append(_figure(figures.drawn_shape(panels), "fig-drawn-shape",
                             "Default and expert gains (baselines phase) and the main method's "
                             "learned gains (protocol phase, first run) against the command."))
        parts.append(_figure(figures.contact_force(forces), "fig-contact-force",
                             f"Normal contact force on the first cell ({' / '.join(panels[0]['title'].split(' / '))})."))
    else:
        parts.append('<p class="note">No recorded episodes (baseline_traces.npz, '
                     'learned_traces.npz) in this folder.</p>')

    best = _study_best(st)
    parts.append("<h2>Gains tried</h2>")
    prot = st.arrays.get("protocol")
    space = best[1] if best else search_space("4d")
    lo, hi = space.lower_upper()
    if prot is not None and st.phases.get("protocol"):
        m0 = st.phases["protocol"]["methods"][0]
        x = np.asarray(prot[f"{m0}/X"], float).reshape(-1, space.dim)
        y = np.asarray(prot[f"{m0}/y"], float).ravel()
        f = np.asarray(prot[f"{m0}/failed"]).ravel()
        if len(x) > 1500:  # keep the page small: an even subsample of the evaluations
            sel = np.linspace(0, len(x) - 1, 1500).astype(int)
            x, y, f = x[sel], y[sel], f[sel]
        parts.append(_figure(figures.parallel_coordinates(x, space.names, lo, hi, y, f,
                                                          best=int(np.argmax(np.where(f, -np.inf, y)))),
                             "fig-gains-tried", f"Evaluations of {m0} over all runs."))
    elif best is not None:
        name, _, cells, x, r, _ = best
        parts.append(_figure(figures.parallel_coordinates(x, space.names, lo, hi, r,
                                                          np.zeros(len(r), bool), best=int(np.argmax(r))),
                             "fig-gains-tried", f"Best gains of {name} of each run (the NPZ "
                             "histories are not in this folder)."))

    parts.append("<h2>Best gains</h2>")
    if best is not None:
        name, _, cells, x, r, et = best
        rows = [(" / ".join(cl), f"{r[i]:.4f}", f"{100 * et[i]:.2f}",
                 *[f"{v:.3g}" for v in x[i]]) for i, cl in enumerate(cells)]
        parts.append(f"<p>{_e(name)}, best of each run:</p>"
                     + _table(["run", "reward", "E_t (cm)", *space.names], rows))
        i = int(np.argmax(r))
        gains = np.asarray(space.expand(np.asarray(x[i], float)))
        p = HexaParams()
        ctrl = dict(mass_kg=p.total_mass_kg, inertia_kgm2=list(p.airframe_inertia_kgm2),
                    parameterisation="source")
        parts.append(f"<p>The best of all runs ({_e(' / '.join(cells[i]))}), in physical units "
                     "(the study simulates the default airframe):</p>")
        parts.append(_gains_tables(gains, ctrl, _learned_names(space)))
    else:
        parts.append('<p class="note">No learning phase has finished yet.</p>')

    parts.append("<h2>Phases</h2>" + _phase_tables(st))
    parts.append("<h2>Config</h2><pre>" + _e("\n".join(
        f"{k} = {json.dumps(v)}" for k, v in c.items() if k != "device")) + "</pre>")
    parts.append("<h2>Machine</h2>" + _machine(c.get("device")))
    return "".join(parts)


def _phase_tables(st: Study) -> str:
    out = []
    ph = st.phases
    if "baselines" in ph:
        b = ph["baselines"]
        rows = [(" / ".join(cl), _num(100 * b["default"]["tracking_error_m"][i], "{:.2f}"),
                 "failed" if b["default"]["failed"][i] else "ok",
                 _num(100 * b["expert"]["tracking_error_m"][i], "{:.2f}"),
                 "failed" if b["expert"]["failed"][i] else "ok") for i, cl in enumerate(b["cells"])]
        out.append(f'<h3>baselines ({b["phase_wall_s"]:.0f} s)</h3>'
                   + _table(["cell", "default E_t (cm)", "", "expert E_t (cm)", ""], rows))
    if "protocol" in ph:
        p = ph["protocol"]
        rows = [(m, _num(float(np.mean(p["best"][m]["reward"])), "{:.3f}"),
                 _num(100 * float(np.mean(p["best"][m]["tracking_error_m"])), "{:.2f}"))
                for m in p["methods"]]
        out.append(f'<h3>protocol ({p["phase_wall_s"]:.0f} s, {p["num_runs"]} learning runs)</h3>'
                   + _table(["method", "mean best reward", "mean best E_t (cm)"], rows))
    if "batch" in ph:
        def row(label, v):
            return (label, v["rounds"], v["budget"], f"{v['run_s']:.1f}", f"{np.mean(v['best_reward']):.3f}",
                    f"{100 * np.mean(v['best_tracking_error_m']):.2f}", sum(v["failures"]))

        # 4-D batch BO per q, then the safe learners in lock-step with it (batch_safe_spaces)
        rows = [row(f"q = {v['q']}", v) for v in ph["batch"]["variants"]]
        rows += [row(v["method"], v) for v in ph["batch"].get("safe_variants", ())]
        out.append(f'<h3>batch ({ph["batch"]["phase_wall_s"]:.0f} s)</h3>'
                   + _table(["variant", "rounds", "episodes", "run s", "mean best reward",
                             "mean best E_t (cm)", "failures"], rows))
    if "robust" in ph:
        r = ph["robust"]
        rows = [(f"{e['shape']} seed {e['seed']}", *(
            f"{100 * a:.2f} / {100 * d:.2f}" for a, d in zip(e["robust_tracking_error_m"],
                                                              e["default_tracking_error_m"])))
            for e in r["evaluations"]]
        mus = r["evaluations"][0]["frictions"] if r["evaluations"] else []
        out.append(f'<h3>robust ({r["phase_wall_s"]:.0f} s): E_t (cm) robust / default gains</h3>'
                   + _table(["run", *[f"mu = {m:g}" for m in mus]], rows))
    if "gradient" in ph:
        g = ph["gradient"]
        rows = [(k, f"{np.mean(v['reward']):.3f}", f"{100 * np.mean(v['tracking_error_m']):.2f}")
                for k, v in g.get("final", {}).items()]
        out.append(f'<h3>gradient ({g["phase_wall_s"]:.0f} s): final gains</h3>'
                   + _table(["method", "mean reward", "mean E_t (cm)"], rows))
    return "".join(out) or '<p class="note">No phase has finished yet.</p>'


# --------------------------------------------------------------------------- entry points
def render_report(run_dir: str, refresh_s: int = DEFAULT_REFRESH_S) -> str:
    """The HTML text of RUN_DIR's report (see module docstring)."""
    run = read_run(run_dir)
    if isinstance(run, LearnRun):
        title = f"mjx-hexa learn: {run.config['run']['name']} ({os.path.basename(os.path.abspath(run_dir))})"
        return _page(title, not run.finished, refresh_s, _learn_body(run))
    title = f"hexarotor study: {run.config['name']} ({os.path.basename(os.path.abspath(run_dir))})"
    return _page(title, not run.finished, refresh_s, _study_body(run))


def write_report(run_dir: str, out: str | None = None, refresh_s: int = DEFAULT_REFRESH_S) -> str:
    """Write RUN_DIR/report.html (or `out`) atomically; returns its path."""
    text = render_report(run_dir, refresh_s)
    out = out or os.path.join(run_dir, REPORT_NAME)
    tmp = out + ".tmp"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
    os.replace(tmp, out)  # a reloading browser never sees half a page
    return out


class LiveReport:
    """Callback that refreshes a run's report at most every `min_interval_s` (always when the run
    finishes): pass it as `learn(..., on_progress=LiveReport())`. A failure to write the report
    is reported once through `echo` and never stops the run."""

    def __init__(self, min_interval_s: float = 3.0, refresh_s: int = DEFAULT_REFRESH_S, echo=None):
        self.min_interval_s, self.refresh_s, self.echo = min_interval_s, refresh_s, echo
        self._last = -float("inf")
        self._warned = False
        self.writes = 0

    def __call__(self, run_dir: str, finished: bool = False):
        now = time.monotonic()
        if not finished and now - self._last < self.min_interval_s:
            return None
        self._last = now
        try:
            path = write_report(run_dir, refresh_s=self.refresh_s)
        except Exception as e:  # the report is a view; the run matters more
            if self.echo and not self._warned:
                self.echo(f"warning: could not write {REPORT_NAME}: {type(e).__name__}: {e}")
            self._warned = True
            return None
        self.writes += 1
        return path


class StudyProgress:
    """The live state of a running study (progress.json) and its report, refreshed per round."""

    def __init__(self, out_dir: str, phases, min_interval_s: float = 3.0,
                 refresh_s: int = DEFAULT_REFRESH_S, echo=None):
        self.out_dir = out_dir
        self.state = dict(phases=list(phases), phase=None, round=0, rounds=0, seconds=0.0,
                          finished=False)
        self.live = LiveReport(min_interval_s, refresh_s, echo)

    def _write(self, force=False):
        path = os.path.join(self.out_dir, STUDY_PROGRESS)
        with open(path + ".tmp", "w", encoding="utf-8") as f:
            json.dump(dict(self.state, updated=time.time()), f)
        os.replace(path + ".tmp", path)
        self.live(self.out_dir, finished=force)

    def phase(self, name: str):
        self.state.update(phase=name, round=0, rounds=0)
        self._write(force=True)

    def round(self, i: int, n: int, seconds: float):
        self.state.update(round=int(i), rounds=int(n), seconds=float(seconds))
        self._write()

    def finish(self):
        self.state.update(phase=None, finished=True)
        self._write(force=True)
