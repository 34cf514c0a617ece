"""The BO side of a learn round: one `bo.ask` (GP fit + local acquisition search) at the settings of
`mjx_hexa/configs/learn_reference.toml` (4-D, local optimiser: a box around every buffer row,
2,000 samples a box, 5 restarts a box, 50 Adam steps), and its parts, with the acquisition over
the samples in its point form (a vmap of one-point posteriors, the code before the batched form)
and in its batched form (`make_acquisition(...).batch`, one `gp.predict` over the rows), measured
in the same run. Writes JSON.

  PYTHONPATH=$PWD JAX_PLATFORMS=cpu python benchmarks/bench_acquisition.py --out docs/bench/acquisition_cpu.json

The GP is told `--observations` synthetic points of a smooth 4-D reward in a `budget`-row buffer
(the learn's buffer: 50), as a mid-run round sees it.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import gp_jax  # noqa: E402
from benchmarks.profile_step import device_info, git_state, write_doc  # noqa: E402
from gp_jax import acquisition as acqm  # noqa: E402
from gp_jax import bo  # noqa: E402
from gp_jax import gp as gpm  # noqa: E402
from gp_jax import optimize as opt  # noqa: E402
from mjx_hexa.app import config as cfgm  # noqa: E402
from mjx_hexa.app import learn as lm  # noqa: E402


@contextlib.contextmanager
def point_form_only():
    """`make_acquisition` without its `.batch`: evaluate_batch falls back to the vmapped point form."""
    made = acqm.make_acquisition

    def without_batch(*args, **kwargs):
        acq = made(*args, **kwargs)
        return lambda x: acq(x)

    acqm.make_acquisition = without_batch
    try:
        yield
    finally:
        acqm.make_acquisition = made


def best_of(fn, args, repeats):
    jax.block_until_ready(fn(*args))  # compile and warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return min(times), times


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--observations", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args(argv)
    cfg = cfgm.load("mjx_hexa/configs/learn_reference.toml", {})
    space = lm.build_space(cfg)
    config = lm.build_bo_config(cfg, space.dim)
    d, n = space.dim, a.observations
    rows = []
    with gp_jax.float64():
        key = jax.random.PRNGKey(0)
        x = np.random.default_rng(0).uniform(size=(n, d))
        y = -10 * np.sum((x - 0.3) ** 2, 1) - 5
        state = bo.tell(config, bo.init(config, jnp.asarray(np.stack([np.zeros(d), np.ones(d)])), key),
                        jnp.asarray(x), jnp.asarray(y), jnp.zeros(n, bool))
        params, _, xu, ys, _ = bo.fit_model_with_info(config, state, key)
        mask = bo.model_mask(state)
        post = gpm.posterior(params, xu, ys, mask)
        acq = acqm.make_acquisition(config.acquisition, post, jnp.max(jnp.where(mask, ys, -jnp.inf)),
                                    state.acq_param)
        samples = jax.random.uniform(key, (xu.shape[0] * config.num_samples_per_box, d), jnp.float64)
        unit = jnp.stack([jnp.zeros(d), jnp.ones(d)])
        s, ts = best_of(jax.jit(lambda st, k: bo.fit_model(config, st, k)), (state, key), a.repeats)
        rows.append(dict(part="GP fit", form="-", best_s=s, runs_s=ts))
        values = {}
        for form, ctx in (("point", point_form_only), ("batched", contextlib.nullcontext)):
            with ctx():
                fn = acq if form == "batched" else (lambda xq: acq(xq))
                ev = jax.jit(lambda p, f=fn: opt.evaluate_batch(f, p))
                s, ts = best_of(ev, (samples,), a.repeats)
                values[form] = np.asarray(ev(samples))
                rows.append(dict(part=f"acquisition at {samples.shape[0]} samples", form=form, best_s=s, runs_s=ts))
                loc = jax.jit(lambda k, f=fn: opt.optimize_local(
                    k, f, xu, mask, unit, config.box_frac, config.num_samples_per_box,
                    config.num_restarts_per_box, config.num_steps))
                s, ts = best_of(loc, (key,), a.repeats)
                rows.append(dict(part="local search (samples + ascents)", form=form, best_s=s, runs_s=ts))
                s, ts = best_of(jax.jit(lambda st, k: bo.ask(config, st, k)), (state, key), a.repeats)
                rows.append(dict(part="bo.ask (fit + search)", form=form, best_s=s, runs_s=ts))
        finite = np.isfinite(values["point"]) & np.isfinite(values["batched"])
        diff = float(np.max(np.abs(values["point"][finite] - values["batched"][finite])))
    for r in rows:
        print(f"{r['part']:40s} {r['form']:8s} {r['best_s']:.4f} s", flush=True)
    print(f"largest difference of the two forms' values: {diff:.3g}")
    write_doc(a.out, dict(what=__doc__.split("\n\n")[0], command="python " + " ".join(sys.argv),
                          device=device_info(), git=git_state(), observations=n, buffer_rows=int(xu.shape[0]),
                          settings={k: getattr(config, k) for k in (
                              "optimizer", "conditioning", "acquisition", "fit_optimizer", "fit_restarts",
                              "num_samples_per_box", "num_restarts_per_box", "num_steps", "box_frac")},
                          rows=rows, largest_value_difference=diff))


if __name__ == "__main__":
    main()
