"""`mjx-hexa`: evaluate gains, learn gains with BO, render an episode, write a run's report, export
its gains, run the demo.

Every subcommand reads a TOML config (--config; defaults otherwise), applies flag overrides
(--set SECTION.KEY=VALUE and the shortcut flags), prints the resolved config and saves it beside
the results (default folder: results/mjx-hexa/<command>). Exit codes: 0 ok, 2 bad usage or bad
input (one line on stderr naming the field), 1 an unexpected error, 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import shlex
import sys

from ..learning import runlock
from . import compile_cache, interrupts

EPILOG = """examples:
  mjx-hexa evaluate --gains expert --shape square --surface silver --preset reference
  mjx-hexa learn --config mjx_hexa/configs/learn_fast.toml --out results/learn/run1
  mjx-hexa learn --out results/learn/run1 --resume      # after a crash, kill or Ctrl-C
  mjx-hexa render --from-run results/learn/run1
  mjx-hexa report results/learn/run1            # report.html (learn and study write it live)
  mjx-hexa export results/learn/run1 --format ros2
  mjx-hexa demo --preset fast
studies: python -m experiments.hexarotor.run | experiments.random_functions.run --config FILE

config sections: [run] [task] [episode] [gains] [learn] [evaluate] [render];
see docs/cli.md for every key, and mjx_hexa/configs/*.toml for examples."""


class UsageError(ValueError):
    pass


def default_out(command: str) -> str:
    """run.out when neither the config nor a flag sets it: one folder per subcommand."""
    return f"results/mjx-hexa/{command}"


def _common(p: argparse.ArgumentParser):
    g = p.add_argument_group("config")
    g.add_argument("-c", "--config", metavar="FILE",
                   help="TOML config, or the name of a shipped one (tiny, learn_fast, render_fast); "
                   "default: built-in defaults")
    g.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override one config key (TOML value syntax), e.g. --set learn.budget=20")
    g.add_argument("--out", help="results folder (run.out; default results/mjx-hexa/COMMAND)")
    g.add_argument("--seed", type=int, help="PRNG seed (run.seed)")
    g.add_argument("--shape", help="task.shape: circle | square")
    g.add_argument("--surface", help="task.surface: glass | graphite | aluminum | silver | a number mu")
    g.add_argument("--preset", help="task.preset: fast (CPU-sized task) | reference (thesis task)")
    g.add_argument("--progress", choices=("auto", "always", "never"), default="auto",
                   help="progress bar: auto = only on a TTY and when CI is not set")
    g.add_argument("-q", "--quiet", action="store_true", help="do not print the resolved config")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mjx-hexa", description=__doc__, epilog=EPILOG,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", required=True)

    ev = sub.add_parser("evaluate", help="simulate gains on a task; metrics and a figure",
                        description="Simulate one gain set on one task; print and save the metrics "
                        "(out/metrics.json) and a figure of the drawn shape (out/drawn_shape.png).")
    _common(ev)
    ev.add_argument("--gains", help="default | expert | 12 comma-separated numbers (gains.base)")
    ev.add_argument("--no-figure", action="store_true", help="skip the figure (evaluate.figure)")

    le = sub.add_parser("learn", help="one BO learning run on a task (resumable)",
                        description="One Bayesian-optimisation run learning the gains of "
                        "learn.space on one task. Every finished evaluation is appended to "
                        "out/log.jsonl (fsynced); --resume continues from it. Writes "
                        "out/result.json and the resolved config.")
    _common(le)
    le.add_argument("--budget", type=int, help="episodes in total, initial design included (learn.budget)")
    le.add_argument("--n-init", type=int, help="initial design size (learn.n_init)")
    le.add_argument("--space", help="learned gains: 2d | 4d | 12d (learn.space)")
    le.add_argument("--resume", action="store_true",
                    help="continue the run in --out from its log (the config must be unchanged)")
    le.add_argument("--repair-log", action="store_true",
                    help="with --resume: move a truncated last log line aside, and keep only the "
                    "first copy of evaluations logged twice, instead of refusing")
    le.add_argument("--no-report", action="store_true",
                    help="do not write out/report.html while running nor record the best episode")
    le.add_argument("--report-every-s", type=float, default=3.0, metavar="S",
                    help="refresh out/report.html at most every S seconds (default 3)")

    re_ = sub.add_parser("render", help="frames and a GIF of an episode (MuJoCo offscreen)",
                         description="Simulate one episode (MJX, recording its poses) and draw "
                         "it with MuJoCo's offscreen renderer: the drone, the wall and the trace "
                         "drawn on it. Writes "
                         "out/frames/*.png, out/final.png and out/episode.gif. Headless: set "
                         "MUJOCO_GL=egl (default here) or MUJOCO_GL=osmesa.")
    _common(re_)
    re_.add_argument("--gains", help="default | expert | 12 comma-separated numbers (gains.base)")
    re_.add_argument("--from-run", metavar="DIR", help="use the best gains and task of a learn run")
    re_.add_argument("--width", type=int, help="render.width (px)")
    re_.add_argument("--height", type=int, help="render.height (px)")
    re_.add_argument("--fps", type=int, help="render.fps")
    re_.add_argument("--no-frames", action="store_true", help="write only final.png and the GIF")

    rp = sub.add_parser("report", help="report.html of a learn run or a study (self-contained)",
                        description="Write RUN_DIR/report.html: one self-contained page (inline "
                        "SVG, no scripts, no network) with the learning curve, the drawn shape and "
                        "contact force of the best gains, the gains tried, the best gains in "
                        "physical units, the resolved config and the machine. While the run is "
                        "live (no result yet) the page reloads itself. `learn` and `study "
                        "hexarotor` keep it up to date on their own.")
    rp.add_argument("run_dir", metavar="RUN_DIR", help="a learn run's out folder or a study's folder")
    rp.add_argument("--out", help="write here instead of RUN_DIR/report.html")
    rp.add_argument("--refresh-s", type=int, default=5, metavar="S",
                    help="reload interval of a live page (default 5)")

    ex = sub.add_parser("export", help="best gains of a learn run as YAML, JSON or ROS 2 parameters",
                        description="Write the best gains of a learn run with their names, in the "
                        "learned parameterisation and in physical units (N/m, N s/m, N m/rad, "
                        "N m s/rad), with the mass and inertia they were scaled by, the task and "
                        "the surface. --format ros2 writes a ROS 2 parameter file "
                        "(node: ros__parameters: ...).")
    ex.add_argument("run_dir", metavar="RUN_DIR", help="a learn run's out folder")
    ex.add_argument("--format", choices=("yaml", "json", "ros2"), default="yaml")
    ex.add_argument("--out", help="output file, '-' for stdout (default RUN_DIR/gains.yaml, "
                    "gains.json or gains_ros2.yaml)")
    ex.add_argument("--node-name", default="hexa_impedance_controller",
                    help="ROS 2 node name of --format ros2")

    de = sub.add_parser("demo", help="default vs expert gains on 8 tasks in one MJX batch (make demo)",
                        description="Default against expert gains on circle and square over the "
                        "four surfaces in one MJX batch; prints reward and E_t and writes "
                        "OUT/drawn_shapes.png.")
    de.add_argument("--preset", choices=("reference", "fast"), default="reference")
    de.add_argument("--out", default="results/demo")
    return ap


def _gains_value(text: str):
    if text in ("default", "expert"):
        return text
    try:
        return [float(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        raise UsageError(f"--gains: expected default, expert or 12 comma-separated numbers, "
                         f"got {text!r}") from None


def shipped_config(name: str) -> str:
    """`name` if it is a file; else the config of that name shipped in the package
    (`-c tiny` or `-c tiny.toml` outside the repository), else `name` (the loader reports it)."""
    if os.path.exists(name) or os.sep in name:
        return name
    from importlib import resources

    path = resources.files("mjx_hexa.configs") / (name if name.endswith(".toml") else name + ".toml")
    return str(path) if path.is_file() else name


def resolve(args) -> dict:
    from . import config as cfgm

    data = {}
    if args.config:
        args.config = shipped_config(args.config)
        data = cfgm.load(args.config)  # validated alone first, so errors name the file's fields
    over = dict(cfgm.parse_override(s) for s in args.set)
    for flag, key in (("out", "run.out"), ("seed", "run.seed"), ("shape", "task.shape"),
                      ("preset", "task.preset"), ("budget", "learn.budget"),
                      ("n_init", "learn.n_init"), ("space", "learn.space"), ("width", "render.width"),
                      ("height", "render.height"), ("fps", "render.fps")):
        v = getattr(args, flag, None)
        if v is not None:
            over[key] = v
    if getattr(args, "surface", None) is not None:
        try:
            over["task.surface"] = float(args.surface)
        except ValueError:
            over["task.surface"] = args.surface
    if getattr(args, "gains", None):
        over["gains.base"] = _gains_value(args.gains)
        over["gains.values"] = None
    if getattr(args, "no_figure", False):
        over["evaluate.figure"] = False
    if getattr(args, "no_frames", False):
        over["render.frames"] = False
    if args.command == "learn" and args.resume and not args.config and not over.keys() - {"run.out"}:
        # Resume with only --out: take the config from the log.
        from ..learning import runlog
        from . import learn

        out = over.get("run.out", default_out(args.command))
        try:
            header = runlog.read_header(os.path.join(out, learn.LOG_NAME))  # the rest: learn checks it
        except FileNotFoundError:
            raise cfgm.ConfigError(f"--resume: no log at {os.path.join(out, learn.LOG_NAME)}") from None
        cfg = header["config"]
        return cfgm.validate({**cfg, "run": {**cfg["run"], "out": out}})
    merged = {s: {k: v for k, v in t.items() if v is not None} for s, t in data.items()} if data else {}
    for k, v in over.items():
        sec, _, name = k.partition(".")
        merged.setdefault(sec, {})[name] = v
        if v is None:
            merged[sec].pop(name)
    if merged.get("run", {}).get("out") is None:
        merged.setdefault("run", {})["out"] = default_out(args.command)
    return cfgm.validate(merged)


def _print_config(cfg, args, sections):
    from . import config as cfgm

    if args.quiet:
        return
    text = cfgm.to_toml({s: cfg[s] for s in sections})
    print(text, end="")
    print()


def cmd_learn(args) -> int:
    from . import learn

    cfg = resolve(args)
    args.resolved_out = cfg["run"]["out"]
    _print_config(cfg, args, ("run", "task", "episode", "gains", "learn"))
    warn = lambda m: print(m, file=sys.stderr)  # noqa: E731
    on_progress, scene = None, None
    if not args.no_report:
        if not args.report_every_s >= 0:
            raise UsageError(f"--report-every-s: must be >= 0, got {args.report_every_s}")
        from ..sim.scene import make_scene
        from .best_trace import record_best_trace
        from .report import LiveReport

        scene = make_scene()
        live = LiveReport(min_interval_s=args.report_every_s, echo=warn)

        def on_progress(out, finished):
            if finished:  # the episode of the best gains, for the final report
                try:
                    record_best_trace(out, scene)
                except Exception as e:  # the report is a view; the run itself has finished
                    warn(f"warning: could not record the best episode: {type(e).__name__}: {e}")
            live(out, finished)

    res = learn.learn(cfg, resume=args.resume, repair_log=args.repair_log,
                      show_progress=args.progress, echo=warn, scene=scene, on_progress=on_progress)
    s = res.summary
    names = ", ".join(f"{n} = {v:.3f}" for n, v in zip(s["learned"], s["best_x"]))
    print(f"best reward {s['best_reward']:.4f} at evaluation {s['best_index']} ({names}); "
          f"E_t = {100 * (s['best_tracking_error_m'] or float('nan')):.2f} cm; "
          f"{s['failures']} failures in {s['evaluations']} evaluations"
          + (f" ({s['resumed_from']} from the log)" if s["resumed_from"] else ""))
    print(f"wrote {os.path.join(cfg['run']['out'], 'result.json')}, log {learn.LOG_NAME}, config.toml"
          + ("" if args.no_report else ", report.html, best_trace.npz"))
    return 0


def cmd_report(args) -> int:
    from .report import write_report

    if args.refresh_s < 1:
        raise UsageError(f"--refresh-s: must be >= 1, got {args.refresh_s}")
    print(f"wrote {write_report(args.run_dir, args.out, args.refresh_s)}")
    return 0


def cmd_export(args) -> int:
    from .export import export_gains

    path = export_gains(args.run_dir, args.format, args.out, args.node_name)
    if args.out == "-":
        print(path, end="")
    else:
        print(f"wrote {path}")
    return 0


def cmd_demo(args) -> int:
    from . import demo

    demo.main(["--preset", args.preset, "--out", args.out])
    return 0


def cmd_evaluate(args) -> int:
    from ..learning import runlock
    from . import learn as L
    from . import outdir

    cfg = resolve(args)
    args.resolved_out = out = cfg["run"]["out"]
    _print_config(cfg, args, ("run", "task", "episode", "gains", "evaluate"))
    gains = L.base_gains(cfg)
    task = L.build_task(cfg)
    figure = cfg["evaluate"]["figure"]
    spec = L.build_spec(cfg, task, record_every=10 if figure else 0)
    outdir.prepare(out)  # before the simulation, which can take hours for a large batch
    with runlock.acquire(out):
        return _evaluate(cfg, args, gains, task, spec, figure, out)


def _evaluate(cfg, args, gains, task, spec, figure, out) -> int:
    import jax
    import numpy as np

    from ..learning.objective import observation
    from ..sim.evaluation import evaluate_in_chunks
    from ..sim.rollout import RolloutOptions
    from ..sim.scene import make_scene
    from . import config as cfgm
    from . import learn as L
    from .plots import plot_drawn_shapes, surface_label

    m = evaluate_in_chunks(make_scene(), gains[None], task, spec,
                           RolloutOptions(physics=cfg["evaluate"]["physics"]),
                           chunk_size=cfg["evaluate"]["chunk_size"], max_batch=cfg["evaluate"]["max_batch"])
    rec = L.observation_records(jax.tree_util.tree_map(np.asarray, observation(m, (1,))), 1)[0]
    L.atomic_write(os.path.join(out, "config.toml"), cfgm.to_toml(cfg))
    result = dict(gains=gains.tolist(), task=L.task_record(cfg, task), **rec, device=L.device_info())
    L.atomic_write(os.path.join(out, "metrics.json"), json.dumps(result, indent=1))
    mt = rec["metrics"]
    print(f"reward {rec['reward']:.4f}  E_t {100 * mt['tracking_error_m']:.2f} cm  rotation error "
          f"{mt['rotation_error_rad']:.4f} rad  peak force {mt['peak_contact_force_n']:.2f} N  "
          f"contact {100 * mt['contact_fraction']:.0f} %  "
          + ("ok" if not rec["failed"] else f"FAILED: {rec['failure_reason']}"))
    print("terms: " + ", ".join(f"{k} {v:.4f}" for k, v in mt["terms"].items()))
    if figure:
        tr = jax.tree_util.tree_map(lambda x: np.asarray(x)[0], m.trace)
        t = cfg["task"]
        mu = float(np.asarray(task.friction))
        panel = dict(title=f"{t['shape']}, {surface_label(mu)}", surface=tr["surface_pos"],
                     tracing=tr["tracing"], tools=[("tool", tr["tool_pos"], mt["tracking_error_m"])])
        path = plot_drawn_shapes([[panel]], os.path.join(out, "drawn_shape.png"),
                                 title="Tool path on the wall")
        print(f"wrote {path}")
    print(f"wrote {os.path.join(out, 'metrics.json')}")
    return 0


def cmd_render(args) -> int:
    from ..learning import runlock
    from . import learn as L
    from . import outdir

    if args.from_run:
        path = os.path.join(args.from_run, "result.json")
        try:
            with open(path) as f:
                res = json.load(f)
            with open(os.path.join(args.from_run, "config.json")) as f:
                run_cfg = json.load(f)
        except (OSError, ValueError) as e:
            raise UsageError(f"--from-run: cannot read {path} and config.json: {e}") from None
        args.set = [f"task.{k}={json.dumps(v)}" for k, v in run_cfg["task"].items() if v is not None] \
            + [f"episode.{k}={json.dumps(v)}" for k, v in run_cfg["episode"].items() if v is not None] \
            + args.set
        args.gains = ",".join(repr(v) for v in res["best_gains"])
    cfg = resolve(args)
    args.resolved_out = out = cfg["run"]["out"]
    _print_config(cfg, args, ("run", "task", "episode", "gains", "render"))
    gains = L.base_gains(cfg)
    task = L.build_task(cfg)
    from . import render  # mujoco is loaded (main picked MUJOCO_GL first)

    spec = L.build_spec(cfg, task, record_every=render.RECORD_EVERY)
    outdir.prepare(out)
    with runlock.acquire(out):
        return _render(cfg, args, gains, task, spec, out)


def _render(cfg, args, gains, task, spec, out) -> int:
    from ..sim.scene import make_scene
    from . import config as cfgm
    from . import learn as L
    from . import progress, render

    rc = cfg["render"]
    scene = make_scene()
    episode, et = render.record_episode(scene, gains, task, spec)
    bars = []

    def on_frame(i, n):
        if not bars:
            bars.append(progress.bar(n, desc="render", unit="frame", on=progress.enabled(args.progress)))
        bars[0].update(1)

    try:
        frames, times = render.render_frames(
            scene.params, episode, rc["width"], rc["height"], rc["fps"], rc["max_frames"], rc["azimuth"],
            rc["elevation"], rc["distance"], on_frame=on_frame)
    except Exception as e:
        if "GL" in type(e).__name__ or "GL" in str(e) or "context" in str(e).lower():
            raise UsageError(f"render: offscreen OpenGL failed with MUJOCO_GL="
                             f"{os.environ.get('MUJOCO_GL')!r}: {e}. Install libegl1 or "
                             "libosmesa6 (make gl-deps) or try MUJOCO_GL=osmesa") from None
        raise
    finally:
        for b in bars:
            b.close()
    if render.is_blank(frames[-1]):
        raise RuntimeError("render: the rendered image is blank (broken GL backend?)")
    paths = render.write_outputs(frames, times, out, label=f"E_t = {100 * et:.1f} cm",
                                 gif=rc["gif"], png=rc["frames"], fps=rc["fps"])
    L.atomic_write(os.path.join(out, "config.toml"), cfgm.to_toml(cfg))
    print(f"{len(frames)} frames of {times[-1]:.2f} s (the MJX episode, E_t = {100 * et:.2f} cm, "
          f"MUJOCO_GL={os.environ.get('MUJOCO_GL')})")
    for k, v in paths.items():
        print(f"wrote {k}: {v}")
    return 0


def import_mjx_quietly():
    """Import MuJoCo MJX with its stdout notice ("Failed to import warp", printed when the optional
    Warp backend is absent) swallowed: the tool uses the JAX backend only. Call it first thing."""
    if "mujoco.mjx" not in sys.modules:
        with contextlib.redirect_stdout(io.StringIO()):
            import mujoco.mjx  # noqa: F401


# What the first Ctrl-C says, and whether the command stops at a safe point (else it quits at once).
_ON_INTERRUPT = {
    "learn": ("interrupt: stopping once the evaluation in flight is logged", True),
    "evaluate": ("interrupt: quitting", False),
    "render": ("interrupt: quitting", False),
    "report": ("interrupt: quitting", False),
    "export": ("interrupt: quitting", False),
    "demo": ("interrupt: quitting", False),
}


def _resume_hint(args) -> str:
    if args.command == "learn":
        out = getattr(args, "resolved_out", None)
        if out is None:
            return "nothing was started"
        return ("every finished evaluation is in the log; continue with: "
                + shlex.join(["mjx-hexa", "learn", "--out", out, "--resume"]))
    return ""


def load_mujoco(for_render: bool = False) -> None:
    """Import mujoco, which reads MUJOCO_GL and loads its OpenGL backend at import: a bad value or a
    missing library is a one-line UsageError here, not a traceback in the middle of a command.
    for_render: pick EGL when MUJOCO_GL is unset (rendering needs an OpenGL backend)."""
    if for_render and "mujoco" not in sys.modules:
        os.environ.setdefault("MUJOCO_GL", "egl")
        if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
            os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
    gl = os.environ.get("MUJOCO_GL")
    try:
        import mujoco  # noqa: F401

        import_mjx_quietly()
    except Exception as e:
        if gl is None:
            raise
        why = " ".join(str(e).split()) or type(e).__name__
        raise UsageError(f"MUJOCO_GL={gl!r}: mujoco cannot load this OpenGL backend ({why}); use "
                         "MUJOCO_GL=egl or osmesa (install them with make gl-deps), glfw on a "
                         "desktop, or leave MUJOCO_GL unset (only render needs OpenGL)") from None


def _os_error(e: OSError, args) -> str:
    from .outdir import describe

    out = getattr(args, "resolved_out", None)
    inside = out is not None and e.filename is not None and os.path.abspath(str(e.filename)).startswith(
        os.path.abspath(out))
    return ("run.out: " if inside else "") + describe(e)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = dict(evaluate=cmd_evaluate, learn=cmd_learn, render=cmd_render,
                   report=cmd_report, export=cmd_export, demo=cmd_demo)
    prog = f"mjx-hexa {args.command}"
    message, safe_points = _ON_INTERRUPT[args.command]
    try:
        load_mujoco(args.command == "render")
        compile_cache.enable()
        # Interrupted: the hint is printed and the process ends with os._exit(130) (see interrupts).
        return interrupts.run(lambda: handler[args.command](args), hint=lambda: _resume_hint(args),
                              message=f"{prog}: {message}", safe_points=safe_points, prog=prog)
    except (ValueError, FileExistsError, FileNotFoundError, runlock.RunLockedError) as e:
        msg = " ".join(str(e).split())
        print(f"mjx-hexa {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except OSError as e:  # writing results: a full disk, a folder made read-only mid-run
        print(f"mjx-hexa {args.command}: error: {_os_error(e, args)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
