"""gp_jax against BoTorch and fmfn bayes_opt: wall time per BO round and sample efficiency on one
CPU in one run, plus a device mode that advances 1,000 vmapped gp_jax runs by one round.

  python benchmarks/bench_bo.py                  # full CPU run (timing + efficiency at 20 seeds x 50)
  python benchmarks/bench_bo.py --quick          # small subset, ~3 min on a loaded 2-core box
  python benchmarks/bench_bo.py --parts timing --cells '12,200,1'   # chosen cells only
  python benchmarks/bench_bo.py --parts timing   # one part (timing | efficiency)
  python benchmarks/bench_bo.py --parts timing --cells '12,200,1' --gpjax-fits adam,lbfgs --no-baselines
                                                 # gp_jax's Adam and L-BFGS fits, interleaved, no torch
  python benchmarks/bench_bo.py --plot-only      # redraw PNGs from the JSON already written
  python benchmarks/bench_bo.py --merge-timing DIR/bench_bo_timing.json   # fold re-measured cells in
  python benchmarks/bench_bo.py --gpu-round      # one vmapped round of 1,000 runs on jax.devices()[0]

Outputs go to results/bench_bo/ (`--out`): bench_bo_timing.{json,png},
bench_bo_efficiency.{json,png}, bench_bo_gpu_round.json. BoTorch, torch and bayes_opt are
imported lazily, so `--gpu-round` needs only gp_jax. The persistent XLA cache is switched off so
that the reported compile times are real compiles.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import hashlib
import json
import math
import os
import platform
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_compilation_cache", False)
jax.config.update("jax_enable_x64", True)  # a gp_jax-only program: float64 throughout

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import gp_jax as gj  # noqa: E402
from gp_jax import bo  # noqa: E402

DEFAULT_OUT = Path("results/bench_bo")

# Settings shared by every gp_jax configuration here, chosen to match BoTorch's
# optimize_acqf(num_restarts=10, raw_samples=512) as closely as the two designs allow.
GPJAX_SETTINGS = dict(
    acquisition="logei",
    acq_param=0.0,
    optimizer="global",
    batch_method="kriging_believer",
    kernel="matern52",
    num_raw_samples=512,
    num_restarts=10,
    num_steps=50,
    # One warm-started fit per round: restart 0 continues from the previous round's
    # hyperparameters (30 Adam steps), with a log-normal prior on the unit-cube lengthscales
    # (median 0.37). Chosen among 5 fits on seeds 0-19 (benchmarks/bench_bo_settings.py,
    # docs/benchmarks_bo.md); the efficiency part runs seeds 20-39.
    fit_restarts=1,
    fit_steps=30,
    fit_warm_start=True,
    lengthscale_prior="lognormal",
    prior_params=(-1.0, 1.0),
)
# gp_jax fits that `--gpjax-fits` times side by side (one child process each, rounds interleaved)
# and `--gpjax-fit` runs in the efficiency part; each overrides GPJAX_SETTINGS. "adam" is the
# setting above; "lbfgs" the bounded log-space L-BFGS fit (gp_jax/fit.py), warm-started the same
# way, at most 30 iterations per round and stopping at the tolerances below.
GPJAX_FITS = {
    "adam": {},
    "lbfgs": dict(fit_optimizer="lbfgs", fit_steps=30),
}


def gpjax_lib(fit: str) -> str:
    """Result key of a gp_jax fit: "gp_jax" for the default ("adam"), "gp_jax_<fit>" otherwise."""
    return "gp_jax" if fit == "adam" else f"gp_jax_{fit}"


def _now():
    return time.perf_counter()


def loadavg():
    try:
        return list(os.getloadavg())
    except OSError:
        return None


def versions(with_baselines: bool):
    import importlib.metadata as md

    out = dict(python=platform.python_version(), jax=jax.__version__, numpy=np.__version__)
    names = ["jaxlib", "optax"] + (["torch", "botorch", "gpytorch", "bayesian-optimization",
                                    "scikit-learn", "scipy"] if with_baselines else [])
    for name in names:
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def machine_info():
    dev = jax.devices()[0]
    cpu_model = None
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu_model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return dict(platform=dev.platform, device_kind=getattr(dev, "device_kind", str(dev)),
                device_count=jax.device_count(), host_cpus=os.cpu_count(), cpu_model=cpu_model,
                hostname=platform.node(), loadavg_start=loadavg())


def write_json(path: Path, obj):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=1))
    print(f"wrote {path}", flush=True)


# --------------------------------------------------------------------------- objective for timing
def bumps(dims: int, seed: int = 0, num_bumps: int = 4):
    """Smooth Hartmann-like test surface on [0, 1]^d: a weighted sum of anisotropic Gaussian bumps.

    Returns f: X (k, d) numpy -> (k,). Widths scale with sqrt(d) so the surface stays informative
    (neither flat nor a needle) at d = 12.
    """
    rng = np.random.default_rng(1000 + dims + seed)
    centres = rng.uniform(0.1, 0.9, (num_bumps, dims))
    inv_width = rng.uniform(1.0, 6.0, (num_bumps, dims)) / math.sqrt(dims)
    weights = np.linspace(1.0, 0.4, num_bumps)

    def f(X):
        X = np.atleast_2d(np.asarray(X, np.float64))
        z = ((X[:, None, :] - centres[None]) * inv_width[None]) ** 2
        return np.sum(weights * np.exp(-np.sum(z, axis=-1)), axis=-1)

    return f


def timing_data(dims: int, n: int, seed: int = 0):
    rng = np.random.default_rng(seed * 7919 + dims * 31 + n)
    X = rng.uniform(0.0, 1.0, (n, dims))
    return X, bumps(dims)(X)


class CellTimeout(BaseException):
    """Raised by SIGALRM; a BaseException so library `except Exception` blocks cannot swallow it."""


def _alarm(signum, frame):
    raise CellTimeout()


def timed(fn, timeout_s):
    """(seconds, None) or (None, 'timeout') for fn() under a wall-clock cap (SIGALRM)."""
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    t0 = _now()
    try:
        fn()
        return _now() - t0, None
    except CellTimeout:
        return None, "timeout"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


# --------------------------------------------------------------------------- one BO round per library
def gpjax_config(dims, budget, q, n_init=10, fit="adam"):
    return bo.BOConfig(dims=dims, budget=budget, n_init=min(n_init, budget), q=q,
                       **dict(GPJAX_SETTINGS, **GPJAX_FITS[fit]))


def gpjax_state(cfg, X, y, key):
    """A BOState holding the n rows of X, y, as a BO loop would have it at this round.

    With warm-started fits (cfg.fit_warm_start) the state also carries the previous round's
    hyperparameters. Here they come from a thorough cold fit (8 restarts x 100 steps of the config's
    optimiser) to the rows before this round (all but the last q): the converged model of the loop so far.
    """
    unit = np.stack([np.zeros(cfg.dims), np.ones(cfg.dims)])
    state = bo.init(cfg, unit, key)
    if cfg.fit_warm_start:
        q = cfg.q
        prev = bo.tell(cfg, state, X[:-q], y[:-q])
        cold = dataclasses.replace(cfg, fit_restarts=8, fit_steps=100, fit_warm_start=False)
        params = jax.jit(lambda s, k: bo.fit_model(cold, s, k)[0])(prev, key)
        state = dataclasses.replace(state, gp_params=params)
    return bo.tell(cfg, state, X, y)


def gpjax_round_fn(cfg, state, key):
    """Compile `propose` for this state; returns (compile_s, round_fn(key) -> (q, d) numpy)."""
    candidates = jax.jit(lambda s, k: bo.propose(cfg, s, k)[0])
    t0 = _now()
    compiled = candidates.lower(state, key).compile()
    compile_s = _now() - t0
    jax.block_until_ready(compiled(state, key))  # first execution (allocations) not timed

    def round_fn(k):
        return np.asarray(jax.block_until_ready(compiled(state, k)))

    return compile_s, round_fn


def gpjax_worker(d, n, q, fit="adam"):
    """Child process: compile, then time one round per 'r' line read on stdin (protocol '@@ json').

    A jitted XLA call cannot be interrupted by a signal, so the parent caps gp_jax by killing
    this process instead.
    """
    X, y = timing_data(d, n)
    cfg = gpjax_config(d, n, q, fit=fit)
    key = jax.random.PRNGKey(d * 1000 + n + q)
    state = gpjax_state(cfg, X, y, key)
    t0 = _now()
    compile_s, round_fn = gpjax_round_fn(cfg, state, key)
    first_s = _now() - t0 - compile_s
    info = jax.jit(lambda s, k: bo.propose(cfg, s, k)[1].fit_info)(state, key)  # what the timed fit does
    fit = dict(ok=bool(info.ok), iterations=int(info.num_iterations), evaluations=int(info.num_evaluations),
               converged=bool(info.converged), log_posterior=float(info.log_posterior))
    print("@@ " + json.dumps(dict(compile_s=compile_s, first_call_s=first_s, fit=fit)), flush=True)
    for line in sys.stdin:
        r = int(line)
        t0 = _now()
        round_fn(jax.random.PRNGKey(r + 1))
        print("@@ " + json.dumps(dict(round_s=_now() - t0)), flush=True)


class GpJaxProcess:
    """Parent side of gpjax_worker: every reply is awaited under a wall-clock cap."""

    def __init__(self, d, n, q, fit="adam"):
        self.proc = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--worker", f"{d},{n},{q},{fit}"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)

    def reply(self, timeout_s):
        end = _now() + timeout_s
        while True:
            left = end - _now()
            if left <= 0 or not select.select([self.proc.stdout], [], [], left)[0]:
                return None
            line = self.proc.stdout.readline()
            if not line:
                return None
            if line.startswith("@@ "):
                return json.loads(line[3:])

    def round(self, r, timeout_s):
        self.proc.stdin.write(f"{r}\n")
        self.proc.stdin.flush()
        out = self.reply(timeout_s)
        return None if out is None else out["round_s"]

    def close(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()


def botorch_round(X, y, q, seed, num_restarts=10, raw_samples=512):
    """Fit a SingleTaskGP (defaults) by fit_gpytorch_mll, then optimise LogEI (q=1) or qLogEI."""
    import torch
    from botorch.acquisition import LogExpectedImprovement, qLogExpectedImprovement
    from botorch.fit import fit_gpytorch_mll
    from botorch.models import SingleTaskGP
    from botorch.optim import optimize_acqf
    from gpytorch.mlls import ExactMarginalLogLikelihood

    torch.manual_seed(seed)
    Xt = torch.as_tensor(X, dtype=torch.float64)
    Yt = torch.as_tensor(y, dtype=torch.float64).reshape(-1, 1)
    model = SingleTaskGP(Xt, Yt)
    fit_gpytorch_mll(ExactMarginalLogLikelihood(model.likelihood, model))
    best_f = Yt.max()
    acq = LogExpectedImprovement(model, best_f=best_f) if q == 1 else qLogExpectedImprovement(model, best_f=best_f)
    d = X.shape[1]
    bounds = torch.stack([torch.zeros(d, dtype=torch.float64), torch.ones(d, dtype=torch.float64)])
    cand, _ = optimize_acqf(acq, bounds=bounds, q=q, num_restarts=num_restarts, raw_samples=raw_samples)
    return cand.detach().numpy()


def bayes_opt_optimizer(X, y, seed, bounds=None):
    """A BayesianOptimization (library defaults) with the observations registered."""
    from bayes_opt import BayesianOptimization

    d = X.shape[1]
    if bounds is None:
        bounds = np.stack([np.zeros(d), np.ones(d)])
    names = [f"x{i:02d}" for i in range(d)]
    opt = BayesianOptimization(f=None, pbounds={k: (float(bounds[0, i]), float(bounds[1, i]))
                                                for i, k in enumerate(names)},
                               random_state=seed, verbose=0, allow_duplicate_points=True)
    for xi, yi in zip(X, y):
        opt.register(params=dict(zip(names, map(float, xi))), target=float(yi))
    return opt, names


def bayes_opt_suggest(opt, names):
    s = opt.suggest()
    return np.array([s[k] for k in names])


def quiet_warnings():
    import warnings

    warnings.filterwarnings("ignore")


# --------------------------------------------------------------------------- part 1: time per round
def run_timing(args, out: Path):
    quiet_warnings()
    fits = [f.strip() for f in args.gpjax_fits.split(",") if f.strip()]
    unknown = set(fits) - set(GPJAX_FITS)
    if unknown:
        sys.exit(f"--gpjax-fits: unknown {sorted(unknown)}; known {sorted(GPJAX_FITS)}")
    gp_libs = {gpjax_lib(f): f for f in fits}
    if not args.no_baselines:
        import torch

    if args.cells:
        cells = [tuple(map(int, c.split(","))) for c in args.cells.split(";") if c.strip()]
        repeats, repeats_q64 = args.repeats, args.repeats_q64
    elif args.quick:
        cells = [(2, 50, 1), (12, 50, 1), (4, 50, 64)]
        repeats, repeats_q64 = 2, 1
    else:
        cells = [(d, n, q) for q in (1, 64) for d in (2, 4, 12) for n in (50, 200, 500)]
        repeats, repeats_q64 = args.repeats, args.repeats_q64
    load_start = loadavg()
    rows = []
    capped_at = {}  # (lib, d, q) -> n at which the cap was hit: larger n are skipped
    t_part = _now()
    for d, n, q in cells:
        X, y = timing_data(d, n)
        reps = repeats if q == 1 else repeats_q64
        target = (d, n, q) == (12, 200, 1)
        cap = args.target_timeout_s if target and not args.quick else args.timeout_s
        baselines = [] if args.no_baselines else ["botorch"] + (["bayes_opt"] if q == 1 else [])
        libs = list(gp_libs) + baselines
        times = {k: [] for k in libs}
        status = {k: "ok" for k in libs}
        for lib in libs:
            if (lib, d, q) in capped_at and not target:
                status[lib] = f"skipped (cap hit at n={capped_at[lib, d, q]})"
        la0 = loadavg()
        compile_s = {lib: None for lib in gp_libs}
        first_s = {lib: None for lib in gp_libs}
        fit_info = {lib: None for lib in gp_libs}
        workers = {}
        for lib, fit in gp_libs.items():
            if status[lib] == "ok":
                workers[lib] = GpJaxProcess(d, n, q, fit)
                info = workers[lib].reply(args.compile_timeout_s + cap)
                if info is None:
                    status[lib] = "timeout"
                else:
                    compile_s[lib], first_s[lib], fit_info[lib] = info["compile_s"], info["first_call_s"], info["fit"]
        bo_opt = bayes_opt_optimizer(X, y, 0) if "bayes_opt" in libs else None
        for r in range(reps):  # interleaved: gp_jax (each fit), botorch, bayes_opt, gp_jax, ...
            for lib in libs:
                if status[lib] != "ok":
                    continue
                if lib in gp_libs:
                    t = workers[lib].round(r, cap)
                    err = "timeout" if t is None else None
                elif lib == "botorch":
                    t, err = timed(functools.partial(botorch_round, X, y, q, r), cap)
                else:
                    t, err = timed(functools.partial(bayes_opt_suggest, *bo_opt), cap)
                if err:
                    status[lib] = "timeout"  # a later rep hit the cap: times_s holds the completed ones
                else:
                    times[lib].append(t)
        for worker in workers.values():
            worker.close()
        for lib in libs:
            if status[lib] == "timeout" and (lib, d, q) not in capped_at:
                capped_at[lib, d, q] = n
        la1 = loadavg()
        row = dict(d=d, n=n, q=q, repeats=reps, timeout_s=cap, loadavg_before=la0, loadavg_after=la1)
        for lib in gp_libs:
            row[f"{lib}_compile_s"], row[f"{lib}_first_call_s"] = compile_s[lib], first_s[lib]
            row[f"{lib}_fit"] = fit_info[lib]  # the timed round's fit (the same every repeat but the key)
        for lib in libs:
            row[lib] = dict(times_s=times[lib], median_s=float(np.median(times[lib])) if times[lib] else None,
                            status=status[lib])
        rows.append(row)
        msg = " ".join(f"{lib}={row[lib]['median_s']:.3g}s" if row[lib]["median_s"] else f"{lib}={status[lib]}"
                       for lib in libs)
        comp = " ".join(f"{lib}={c:.1f}s" for lib, c in compile_s.items() if c is not None)
        print(f"[timing] d={d:2d} n={n:3d} q={q:2d}  compile: {comp}  {msg}  load={la1[0]:.2f}", flush=True)
    result = dict(
        part="timing", quick=args.quick, machine=dict(machine_info(), loadavg_start=load_start),
        versions=versions(not args.no_baselines),
        torch_threads=None if args.no_baselines else torch.get_num_threads(), loadavg_end=loadavg(),
        wall_s=_now() - t_part, gpjax_fits={gpjax_lib(f): dict(GPJAX_FITS[f]) for f in fits},
        objective="bumps: sum of 4 anisotropic Gaussian bumps on [0,1]^d (benchmarks/bench_bo.py)",
        settings=dict(
            gp_jax=dict(GPJAX_SETTINGS, note="jitted bo.propose on a BOState holding exactly n observations "
                        "(buffer size n) and, for the warm start, the hyperparameters of a cold 8 x 100 fit to the "
                        "first n - q rows, in a child process (so a cap can kill it); time excludes compile and the "
                        "first execution; q=64 is "
                        "sequential greedy Kriging believer with hyperparameters fixed over the batch"),
            botorch=dict(model="SingleTaskGP (defaults: RBF with dimension-scaled log-normal lengthscale "
                         "prior, Standardize outcome transform)", fit="fit_gpytorch_mll (scipy L-BFGS-B)",
                         acquisition="LogExpectedImprovement (q=1) / qLogExpectedImprovement (q=64, joint)",
                         optimize_acqf=dict(num_restarts=10, raw_samples=512)),
            bayes_opt=dict(note="BayesianOptimization.suggest() with library defaults: UCB kappa=2.576; "
                           "sklearn GP Matern 5/2 (isotropic), alpha=1e-6, normalize_y, "
                           "n_restarts_optimizer=5; acquisition: 10,000 random points + L-BFGS-B "
                           "(finite differences) from the best 10; q=1 only")),
        cells=rows,
    )
    write_json(out / "bench_bo_timing.json", result)
    return result


# --------------------------------------------------------------------------- part 2: sample efficiency
def problems():
    return {"branin": gj.branin(), "hartmann6": gj.hartmann6()}


def gpjax_efficiency(f, seeds, budget, n_init, fit="adam"):
    cfg = gpjax_config(f.dims, budget, 1, n_init, fit=fit)
    keys = jax.vmap(jax.random.PRNGKey)(jnp.asarray(seeds))
    run = jax.jit(jax.vmap(lambda k: bo.run_bo(cfg, f, f.bounds, k)))
    t0 = _now()
    compiled = run.lower(keys).compile()
    compile_s = _now() - t0
    t0 = _now()
    states = jax.block_until_ready(compiled(keys))
    run_s = _now() - t0
    best = np.asarray(jax.vmap(bo.best_so_far)(states))
    X0 = np.asarray(jax.vmap(lambda k: bo.init(cfg, f.bounds, k).X[:n_init])(keys))
    return best, X0, compile_s, run_s


def botorch_efficiency(f, X0, budget, seed):
    lo, hi = np.asarray(f.bounds[0]), np.asarray(f.bounds[1])
    X = np.array(X0)
    y = np.asarray(f(X))
    while len(y) < budget:
        u = botorch_round((X - lo) / (hi - lo), y, 1, seed * 1000 + len(y))
        x = np.clip(lo + u * (hi - lo), lo, hi)
        X = np.vstack([X, x])
        y = np.concatenate([y, np.asarray(f(x))])
    return np.maximum.accumulate(y)


def bayes_opt_efficiency(f, X0, budget, seed):
    bounds = np.asarray(f.bounds)
    y0 = np.asarray(f(X0))
    opt, names = bayes_opt_optimizer(X0, y0, seed, bounds)
    ys = list(y0)
    while len(ys) < budget:
        x = bayes_opt_suggest(opt, names)
        yi = float(np.asarray(f(x[None]))[0])
        opt.register(params=dict(zip(names, map(float, x))), target=yi)
        ys.append(yi)
    return np.maximum.accumulate(np.array(ys))


def _reused_baselines(args, name, seeds, budget, n_init, X0):
    """The BoTorch and bayes_opt entry of `name` from an earlier efficiency JSON (--reuse-baselines),
    after checking that it ran the same seeds, budget and initial designs; None without the flag.

    Their results do not depend on gp_jax's settings, so a gp_jax-only rerun can reuse them."""
    if not args.reuse_baselines:
        return None
    old = json.loads(Path(args.reuse_baselines).read_text())["functions"][name]
    if (old["seeds"], old["budget"], old["n_init"]) != (seeds, budget, n_init):
        raise SystemExit(f"--reuse-baselines: {name} ran seeds {old['seeds'][0]}..{old['seeds'][-1]}, budget "
                         f"{old['budget']}, n_init {old['n_init']}; this run asks for others")
    if "initial_design_sha1" in old and old["initial_design_sha1"] != _sha1(X0):
        raise SystemExit(f"--reuse-baselines: {name}'s initial designs differ from this run's")
    return old


def _sha1(a) -> str:
    return hashlib.sha1(np.ascontiguousarray(np.asarray(a, np.float64)).tobytes()).hexdigest()


def run_efficiency(args, out: Path):
    quiet_warnings()
    if args.quick:
        num_seeds, budget, n_init, names = 2, 16, 10, ["branin"]
    else:
        num_seeds, budget, n_init, names = args.seeds, args.budget, args.n_init, ["branin", "hartmann6"]
    seeds = list(range(args.seed_offset, args.seed_offset + num_seeds))
    load_start = loadavg()
    t_part = _now()
    funcs = {}
    for name in names:
        f = problems()[name]
        la0 = loadavg()
        best_gj, X0, compile_s, run_s = gpjax_efficiency(f, seeds, budget, n_init, args.gpjax_fit)
        curves = {"gp_jax": best_gj, "botorch": [], "bayes_opt": []}
        wall = {"gp_jax": run_s, "botorch": 0.0, "bayes_opt": 0.0}
        r_gj = f.optimum_value - np.asarray(best_gj)[:, -1]
        print(f"[efficiency] {name}: gp_jax {len(seeds)} seeds in {run_s:.1f} s (compile {compile_s:.1f} s), "
              f"final regret {r_gj.mean():.4g} +- {r_gj.std(ddof=1) / math.sqrt(len(seeds)):.2g}", flush=True)
        reused = _reused_baselines(args, name, seeds, budget, n_init, X0)
        for i, s in enumerate(seeds if reused is None else []):  # interleaved per seed
            t0 = _now()
            curves["botorch"].append(botorch_efficiency(f, X0[i], budget, s))
            wall["botorch"] += _now() - t0
            t0 = _now()
            curves["bayes_opt"].append(bayes_opt_efficiency(f, X0[i], budget, s))
            wall["bayes_opt"] += _now() - t0
            print(f"[efficiency] {name} seed {s}: botorch {wall['botorch']:.0f}s  "
                  f"bayes_opt {wall['bayes_opt']:.0f}s (cumulative)", flush=True)
        entry = dict(dims=f.dims, optimum_value=f.optimum_value, seeds=seeds, budget=budget, n_init=n_init,
                     gp_jax_compile_s=compile_s, wall_s=wall, loadavg_before=la0, loadavg_after=loadavg(),
                     initial_design_sha1=_sha1(X0), libraries={})
        for lib, c in curves.items():
            if reused is not None and lib != "gp_jax":
                entry["libraries"][lib] = reused["libraries"][lib]
                entry["wall_s"][lib] = reused["wall_s"][lib]
                continue
            regret = f.optimum_value - np.asarray(c, np.float64)  # (seeds, budget)
            final = regret[:, -1]
            entry["libraries"][lib] = dict(
                regret_mean=regret.mean(0).tolist(),
                regret_se=(regret.std(0, ddof=1) / math.sqrt(len(seeds))).tolist(),
                log10_regret_mean=np.log10(np.maximum(regret, 1e-12)).mean(0).tolist(),
                final_regret_mean=float(final.mean()),
                final_regret_se=float(final.std(ddof=1) / math.sqrt(len(seeds))),
                final_regret_median=float(np.median(final)),
                final_regret_per_seed=final.tolist(),
            )
        if reused is not None:
            entry["baselines_from"] = str(args.reuse_baselines)
        funcs[name] = entry
        print(f"[efficiency] {name}: final regret " + "  ".join(
            f"{lib} {v['final_regret_mean']:.3g}+-{v['final_regret_se']:.2g}" for lib, v in entry["libraries"].items()),
            flush=True)
    result = dict(
        part="efficiency", quick=args.quick, machine=dict(machine_info(), loadavg_start=load_start), versions=versions(True),
        loadavg_end=loadavg(), wall_s=_now() - t_part,
        settings=dict(
            common="same n_init-point Latin-hypercube initial design per seed for all libraries (drawn by "
                   "gp_jax's bo.init); maximisation form; regret = optimum - best observed",
            gp_jax=dict(GPJAX_SETTINGS, **GPJAX_FITS[args.gpjax_fit], gpjax_fit=args.gpjax_fit,
                        note="all seeds in one jit(vmap(run_bo)) call"),
            botorch="SingleTaskGP + fit_gpytorch_mll, LogEI, optimize_acqf(num_restarts=10, raw_samples=512), "
                    "inputs scaled to the unit cube",
            bayes_opt="library defaults (UCB kappa=2.576), suggest/register loop"),
        functions=funcs,
    )
    write_json(out / "bench_bo_efficiency.json", result)
    return result


# --------------------------------------------------------------------------- part 3: one vmapped round
def run_gpu_round(args, out: Path):
    """One jit(vmap(ask, evaluate, tell)) call that advances `runs` independent runs by one round."""
    runs, d, n, q = args.runs, 4, 50, 1
    f = gj.ackley(d)
    cfg = gpjax_config(d, n + q, q)
    bounds = np.asarray(f.bounds)
    rng = np.random.default_rng(0)
    X = bounds[0] + (bounds[1] - bounds[0]) * rng.uniform(size=(runs, n, d))
    y = np.asarray(jax.vmap(f)(jnp.asarray(X)))
    keys = jax.random.split(jax.random.PRNGKey(0), runs)
    states = jax.vmap(lambda k, Xi, yi: bo.tell(cfg, bo.init(cfg, bounds, k), Xi, yi))(keys, X, y)

    def one_round(state, key):  # gp_jax's round (the driver's and run_bo's), from a given key
        x, state = bo.next_candidates(cfg, dataclasses.replace(state, key=key))
        return bo.tell(cfg, state, x, f(x))

    step = jax.jit(jax.vmap(one_round))
    t0 = _now()
    compiled = step.lower(states, keys).compile()
    compile_s = _now() - t0
    jax.block_until_ready(compiled(states, keys))  # first execution not timed
    times = []
    for r in range(args.gpu_repeats):
        keys_r = jax.random.split(jax.random.PRNGKey(r + 1), runs)
        t0 = _now()
        new = jax.block_until_ready(compiled(states, keys_r))
        times.append(_now() - t0)
    assert int(new.count[0]) == n + q
    mem = None
    try:
        mem = (jax.devices()[0].memory_stats() or {}).get("peak_bytes_in_use")
    except Exception:  # noqa: BLE001
        pass
    result = dict(part="gpu_round", machine=machine_info(), versions=versions(False),
                  sizes=dict(runs=runs, dims=d, n_observations=n, q=q, buffer=n + q, objective=f.name),
                  settings=dict(GPJAX_SETTINGS), compile_s=compile_s, times_s=times,
                  median_s=float(np.median(times)), target_s=2.0, met=bool(np.median(times) < 2.0),
                  peak_bytes_in_use=mem, loadavg_end=loadavg())
    print(f"[gpu-round] {jax.devices()[0]}: {runs} runs x 1 round: median {result['median_s']:.3f}s "
          f"(compile {compile_s:.1f}s)", flush=True)
    write_json(out / "bench_bo_gpu_round.json", result)
    return result


# --------------------------------------------------------------------------- plots (read JSON only)
LIB_STYLE = {"gp_jax": dict(color="C0", marker="o"), "gp_jax_lbfgs": dict(color="C1", marker="D"),
             "botorch": dict(color="C3", marker="s"),
             "bayes_opt": dict(color="C2", marker="^")}


def plot_timing(res, path: Path):
    import matplotlib.pyplot as plt

    cells = res["cells"]
    qs = sorted({c["q"] for c in cells})
    ds = sorted({c["d"] for c in cells})
    fig, axes = plt.subplots(len(qs), len(ds), figsize=(4 * len(ds), 3.4 * len(qs)), squeeze=False,
                             sharey=True)
    for i, q in enumerate(qs):
        for j, d in enumerate(ds):
            ax = axes[i][j]
            sub = sorted((c for c in cells if c["q"] == q and c["d"] == d), key=lambda c: c["n"])
            for lib, st in LIB_STYLE.items():
                pts = [(c["n"], c[lib]["median_s"]) for c in sub if lib in c and c[lib]["median_s"]]
                if pts:
                    ax.plot(*zip(*pts), label=lib, **st)
                capped = [(c["n"], c["timeout_s"]) for c in sub if lib in c and c[lib]["status"] == "timeout"]
                if capped:
                    ax.scatter(*zip(*capped), marker="x", s=80, color=st["color"],
                               label=f"{lib} > {capped[0][1]:.0f} s (cap)")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xticks(sorted({c["n"] for c in sub}) or [50])
            ax.xaxis.set_minor_locator(plt.matplotlib.ticker.NullLocator())
            ax.xaxis.set_major_formatter(plt.matplotlib.ticker.ScalarFormatter())
            ax.set_xlim(35, 700)
            ax.set_title(f"d = {d}, q = {q}")
            ax.set_xlabel("observations n")
            if j == 0:
                ax.set_ylabel("wall time per BO round [s]\n(GP fit + acquisition opt.)")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
    la = res.get("loadavg_end") or [float("nan")]
    fig.suptitle(f"Time per BO round, median of repeats, CPU ({res['machine']['host_cpus']} cores, "
                 f"load avg {la[0]:.1f}); gp_jax excludes compile.\nx = hit the cap; missing point = "
                 f"not run because a smaller n already hit the cap", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    print(f"wrote {path}", flush=True)


def plot_efficiency(res, path: Path):
    import matplotlib.pyplot as plt

    funcs = res["functions"]
    fig, axes = plt.subplots(1, len(funcs), figsize=(5.2 * len(funcs), 3.8), squeeze=False)
    for ax, (name, e) in zip(axes[0], funcs.items()):
        x = np.arange(1, e["budget"] + 1)
        for lib, v in e["libraries"].items():
            m, se = np.asarray(v["regret_mean"]), np.asarray(v["regret_se"])
            st = LIB_STYLE[lib]
            ax.plot(x, m, color=st["color"], label=f"{lib} (final {v['final_regret_mean']:.2g})")
            ax.fill_between(x, np.maximum(m - se, 1e-6), m + se, color=st["color"], alpha=0.2)
        ax.axvline(e["n_init"], color="k", ls=":", lw=0.8)
        ax.set_yscale("log")
        ax.set_xlabel("function evaluations")
        ax.set_ylabel("simple regret (optimum - best seen)")
        ax.set_title(f"{name} (d = {e['dims']}), mean +- s.e. over {len(e['seeds'])} seeds")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    print(f"wrote {path}", flush=True)


def merge_timing(out: Path, other: Path):
    """Replace the cells of out/bench_bo_timing.json that `other` (a --cells run) re-measured."""
    main_p = out / "bench_bo_timing.json"
    res, extra = json.loads(main_p.read_text()), json.loads(Path(other).read_text())
    new = {(c["d"], c["n"], c["q"]): c for c in extra["cells"]}
    res["cells"] = [dict(new[k], remeasured_in=str(other)) if (k := (c["d"], c["n"], c["q"])) in new else c
                    for c in res["cells"]]
    res.setdefault("merged", []).append(dict(path=str(other), cells=[list(k) for k in new],
                                             loadavg_end=extra.get("loadavg_end")))
    write_json(main_p, res)


def plot_all(out: Path):
    for stem, fn in (("bench_bo_timing", plot_timing), ("bench_bo_efficiency", plot_efficiency)):
        p = out / f"{stem}.json"
        if p.exists():
            fn(json.loads(p.read_text()), out / f"{stem}.png")


# --------------------------------------------------------------------------- main
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--quick", action="store_true", help="small subset of the CPU parts")
    ap.add_argument("--cells", help='timing cells "d,n,q;d,n,q" instead of the full grid')
    ap.add_argument("--parts", default="timing,efficiency", help="comma list of timing, efficiency")
    ap.add_argument("--merge-timing", type=Path,
                    help="replace cells of OUT/bench_bo_timing.json with those of this --cells JSON, replot")
    ap.add_argument("--plot-only", action="store_true", help="redraw PNGs from existing JSON")
    ap.add_argument("--gpu-round", action="store_true", help="only the vmapped one-round measurement")
    ap.add_argument("--runs", type=int, default=1000, help="--gpu-round: independent runs")
    ap.add_argument("--gpu-repeats", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3, help="timing repeats per cell, q=1")
    ap.add_argument("--repeats-q64", type=int, default=2, help="timing repeats per cell, q=64")
    ap.add_argument("--timeout-s", type=float, default=20.0, help="cap on one library's round [s]")
    ap.add_argument("--target-timeout-s", type=float, default=120.0,
                    help="cap for the target cell d=12, n=200, q=1 [s]")
    ap.add_argument("--compile-timeout-s", type=float, default=120.0, help="cap on gp_jax compile [s]")
    ap.add_argument("--gpjax-fits", default="adam",
                    help=f"timing: comma list of gp_jax fits to time side by side, from {sorted(GPJAX_FITS)}")
    ap.add_argument("--gpjax-fit", default="adam", choices=sorted(GPJAX_FITS),
                    help="efficiency: the gp_jax fit to run")
    ap.add_argument("--no-baselines", action="store_true",
                    help="timing: gp_jax only (no BoTorch / bayes_opt, no torch import)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--seed-offset", type=int, default=20,
                    help="first seed of the efficiency part; seeds 0-19 were used to choose gp_jax's settings")
    ap.add_argument("--budget", type=int, default=50)
    ap.add_argument("--reuse-baselines", type=Path,
                    help="efficiency: take BoTorch's and bayes_opt's results from this earlier efficiency JSON "
                         "(same seeds, budget and designs) and run only gp_jax")
    ap.add_argument("--n-init", type=int, default=10)
    args = ap.parse_args(argv)
    if args.worker:
        d, n, q, fit = args.worker.split(",")
        gpjax_worker(int(d), int(n), int(q), fit)
        return
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    if args.gpu_round:
        run_gpu_round(args, out)
        return
    if args.merge_timing:
        merge_timing(out, args.merge_timing)
    elif not args.plot_only:
        parts = [p.strip() for p in args.parts.split(",") if p.strip()]
        unknown = set(parts) - {"timing", "efficiency"}
        if unknown:
            sys.exit(f"--parts: unknown {sorted(unknown)}")
        if "timing" in parts:
            run_timing(args, out)
        if "efficiency" in parts:
            run_efficiency(args, out)
    plot_all(out)


if __name__ == "__main__":
    main()
