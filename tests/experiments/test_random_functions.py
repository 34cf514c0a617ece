"""Random-function study: function normalisation, seeding, config validation, tiny run + plot."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.random_functions import config as cfgm
from experiments.random_functions import findings as findm
from experiments.random_functions import functions as fns
from experiments.random_functions import plot as plotm
from experiments.random_functions import results as res
from experiments.random_functions import run as runm

TINY = dict(
    name="tiny", dims=(2,), num_functions=2, acquisitions=("pi",), pi_params=(1e-3, 1e-1),
    optimizers=("global",), sweep_n_init=4, init_designs=("uniform", "lhs"), init_n_inits=(4,),
    bo=dict(budget=12, fit_restarts=1, fit_steps=3, num_raw_samples=32, num_restarts=2, num_steps=3,
            num_samples_per_box=8, num_restarts_per_box=1),
    family=fns.HillsFamily(num_dense=256, num_refine=4, refine_steps=20),
)
CHEAP = fns.HillsFamily(num_dense=256, num_refine=4, refine_steps=20)


@pytest.mark.parametrize("dims", [1, 2])
def test_maximum_is_one_by_dense_search(dims):
    h = fns.sample_batch(jax.random.PRNGKey(3), dims, 6)
    # value at the recorded argmax is 1 ...
    at = jax.vmap(lambda hh: fns.evaluate(hh, hh.argmax[None])[0])(h)
    np.testing.assert_allclose(at, 1.0, atol=1e-12)
    # ... and an independent dense grid never exceeds it (nor falls far below near the max)
    g = jnp.linspace(0.0, 1.0, 2001 if dims == 1 else 301)
    X = g[:, None] if dims == 1 else jnp.stack(jnp.meshgrid(g, g), -1).reshape(-1, 2)
    dense = jax.vmap(lambda hh: fns.evaluate(hh, X))(h)
    assert float(dense.max()) <= 1.0 + 1e-9
    assert float(dense.max(axis=1).min()) > 0.99
    assert float(dense.min()) > 0.0


def test_high_dim_maximum_not_beaten_by_random_search():
    h = fns.sample_batch(jax.random.PRNGKey(4), 5, 3)
    X = jax.random.uniform(jax.random.PRNGKey(5), (3, 20000, 5), jnp.float64)
    v = jax.vmap(fns.evaluate)(h, X)
    assert float(v.max()) <= 1.0 + 1e-9


def test_function_prefix_is_stable_and_seeded():
    a = fns.sample_batch(jax.random.PRNGKey(0), 3, 4, CHEAP)
    b = fns.sample_batch(jax.random.PRNGKey(0), 3, 2, CHEAP)
    c = fns.sample_batch(jax.random.PRNGKey(1), 3, 2, CHEAP)
    np.testing.assert_array_equal(a.centres[:2], b.centres)
    assert not np.allclose(a.centres[:2], c.centres)


def test_config_validation_names_field(tmp_path):
    with pytest.raises(ValueError, match=r"config\.dims\b"):
        cfgm.StudyConfig(name="x", dims=(6,))
    with pytest.raises(ValueError, match=r"config\.acquisitions\b"):
        cfgm.StudyConfig(name="x", acquisitions=("poi",))
    with pytest.raises(ValueError, match=r"config\.num_functions\b"):
        cfgm.StudyConfig(name="x", num_functions=1)
    with pytest.raises(ValueError, match=r"config\.box_frac\b"):
        cfgm.StudyConfig(name="x", bo=dict(box_frac=0.0))
    with pytest.raises(ValueError, match=r"config\.optimizer\b"):  # swept by the grid, not a setting
        cfgm.StudyConfig(name="x", bo=dict(optimizer="local"))
    p = tmp_path / "c.toml"
    p.write_text('name = "x"\nnum_function = 3\n')
    with pytest.raises(ValueError, match=r"config\.num_function\b"):
        cfgm.load(p)
    p.write_text('name = "x"\nfit_steps = 2.5\n')
    with pytest.raises(ValueError, match=r"config\.fit_steps\b"):
        cfgm.load(p)
    p.write_text('dims = [1]\n')
    with pytest.raises(ValueError, match=r"config\.name\b"):
        cfgm.load(p)


def test_shipped_configs_load_and_cover_the_grid():
    full = cfgm.load("experiments/random_functions/full.toml")
    assert full.num_functions >= 100 and full.budget == 50
    assert set(full.dims) == {1, 2, 3, 4, 5, 8, 12}
    names = {c.name for c in full.cells()}
    assert "pi_global_init25_d5" in names and len(names) == 7 * 7
    pi10 = next(c for c in full.cells() if c.name == "pi_global_init10_d3")
    assert (0.001, "lhs") in pi10.variants and len(pi10.variants) == 6
    for n in ("small", "gpu", "sidecheck", "crosscheck"):
        cfgm.load(f"experiments/random_functions/{n}.toml")


def test_tiny_run_and_plot_end_to_end_and_reproducible(tmp_path):
    cfg = cfgm.StudyConfig(**TINY)
    out = tmp_path / "tiny"
    s = runm.run_study(cfg, out, log=lambda _: None)
    assert s["cells_ran"] == 1 and (out / "summary.json").exists() and (out / "aggregate.csv").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["device"]["backend"] == "cpu"
    cells = res.load_cells(out)
    (c,) = cells
    assert c["arrays"]["best_so_far"].shape == (3, 2, 12)  # 2 xi x uniform + 1 lhs, 2 functions
    assert c["config"]["seed"] == 0
    best = c["arrays"]["best_so_far"]
    assert np.all(np.diff(best, axis=-1) >= 0) and np.all(best <= 1.0 + 1e-6)
    # resumable: a second invocation skips the finished cell
    assert runm.run_study(cfg, out, log=lambda _: None)["cells_ran"] == 0
    # same seed -> identical per-cell result in a fresh folder
    runm.run_study(cfg, tmp_path / "again", log=lambda _: None)
    (c2,) = res.load_cells(tmp_path / "again")
    for k in c["arrays"]:
        np.testing.assert_array_equal(c["arrays"][k], c2["arrays"][k])
    # a different config refuses to write into the same folder
    with pytest.raises(ValueError, match="different config"):
        runm.run_study(cfgm.StudyConfig(**{**TINY, "seed": 1}), out, log=lambda _: None)
    written = plotm.make_all(out)
    names = {p.name for p in written}
    assert {"acquisitions_best_global.png", "heatmap_y50_global.png", "init_random_vs_lhs_4.png",
            "cells.csv", "curves.csv", "best_settings.csv"} <= names
    assert all(p.exists() and p.stat().st_size > 0 for p in written)
    # findings: the paired LHS - random difference is the per-function mean of the arrays
    f = findm.findings(cells)
    variants = [tuple(v) for v in c["cell"]["variants"]]
    u, lh = variants.index((1e-3, "uniform")), variants.index((1e-3, "lhs"))
    want = float(np.mean(best[lh, :, -1].astype(np.float64) - best[u, :, -1]))
    got = f["per_dim"]["2"]["init"]["lhs_minus_random_4"]["y12"]["diff"]
    assert got == pytest.approx(want, abs=1e-4)
    # merging folders of other settings is refused, naming the setting
    runm.run_study(cfgm.StudyConfig(**{**TINY, "seed": 1}), tmp_path / "seed1", log=lambda _: None)
    with pytest.raises(SystemExit, match="seed"):
        plotm.merged_cells([out, tmp_path / "seed1"])
    assert len(plotm.merged_cells([out, tmp_path / "again"])) == 1  # same settings: merged, no duplicate


def test_compile_only_compiles_every_cell_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = cfgm.StudyConfig(**TINY)
    lines = []
    (t,) = runm.compile_times(cfg, log=lines.append)
    assert t["cell"] == cfg.cells()[0].name and t["compile_s"] > 0 and t["num_runs"] == 6
    assert len(lines) == 1 and json.loads(lines[0])["cell"] == t["cell"]
    assert not any(tmp_path.iterdir())


def test_initial_points_shared_across_settings():
    a = runm.initial_designs(0, 3, 10, "uniform", 5)
    b = runm.initial_designs(0, 3, 10, "uniform", 3)
    np.testing.assert_array_equal(a[:3], b)
    lhs = np.asarray(runm.initial_designs(0, 3, 10, "lhs", 5))
    # one point per stratum per dimension
    assert all(sorted(np.floor(lhs[i, :, j] * 10).astype(int)) == list(range(10))
               for i in range(5) for j in range(3))
