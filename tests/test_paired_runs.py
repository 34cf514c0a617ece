"""tools/paired_runs.py: E_t paired by variant and seed across two study folders, and a refusal where
their runs are not the same variants and seeds."""

import json
import os
import sys

import numpy as np
import pytest
from scipy import stats

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tools"))
import paired_runs  # noqa: E402

CELLS = [["circle", "glass"], ["square", "glass"]]


def _run(folder, best, cell_idx=(0, 0, 1, 1), seed_idx=(0, 1, 0, 1)):
    os.makedirs(folder)
    res = dict(cells=CELLS, best={m: dict(tracking_error_m=v) for m, v in best.items()})
    with open(os.path.join(folder, "protocol.json"), "w") as f:
        json.dump(res, f)
    np.savez(os.path.join(folder, "protocol.npz"), cell_idx=np.array(cell_idx), seed_idx=np.array(seed_idx))


def test_pairs_by_variant_and_seed_and_counts_variants(tmp_path, capsys):
    _run(tmp_path / "a", {"plain": [0.030, 0.032, 0.040, 0.042]})
    _run(tmp_path / "b", {"safe": [0.031, 0.033, 0.039, 0.041]})
    assert paired_runs.main([f"{tmp_path / 'a'}:plain", f"{tmp_path / 'b'}:safe", "--out", str(tmp_path / "p.json")]) == 0
    row = json.load(open(tmp_path / "p.json"))["vs"][f"{tmp_path / 'b'}:safe"]
    assert json.loads(capsys.readouterr().out)["vs"][f"{tmp_path / 'b'}:safe"] == row
    # differences +1, +1, -1, -1 mm: mean 0, sd 1.155 mm, half-width t(0.975, 3) sd / 2
    d = np.array([1.0, 1.0, -1.0, -1.0]) * 1e-3
    assert row["paired_tracking_error_m"] == pytest.approx(
        [0.0, stats.t.ppf(0.975, 3) * d.std(ddof=1) / 2], abs=1e-12)
    # variant 1: 0.032 vs 0.031 (worse, within 10 %); variant 2: 0.040 vs 0.041 (better)
    assert (row["at_or_below"], row["within_10_percent"], row["variants"]) == (1, 2, 2)


def test_refuses_runs_of_other_seeds_and_unknown_methods(tmp_path, capsys):
    _run(tmp_path / "a", {"plain": [0.03] * 4})
    _run(tmp_path / "b", {"safe": [0.03] * 4}, seed_idx=(1, 0, 1, 0))
    assert paired_runs.main([f"{tmp_path / 'a'}:plain", f"{tmp_path / 'b'}:safe"]) == 2
    assert "variants and seeds in the same order" in capsys.readouterr().err
    assert paired_runs.main([f"{tmp_path / 'a'}:plain", f"{tmp_path / 'a'}:safe"]) == 2
    assert "no method 'safe'" in capsys.readouterr().err


def test_summary_folders_without_npz_take_the_studys_layout(tmp_path):
    # docs/results/<study>/ holds protocol.json and config.json only: runs are cells x seeds, seed fastest
    _run(tmp_path / "a", {"plain": [0.030, 0.032, 0.040, 0.042]})
    os.makedirs(tmp_path / "b")
    with open(tmp_path / "b" / "protocol.json", "w") as f:
        json.dump(dict(cells=CELLS, best={"safe": dict(tracking_error_m=[0.031, 0.033, 0.039, 0.041])}), f)
    with open(tmp_path / "b" / "config.json", "w") as f:
        json.dump(dict(seeds=2, seed=0), f)
    row = paired_runs.compare(f"{tmp_path / 'a'}:plain", [f"{tmp_path / 'b'}:safe"])[f"{tmp_path / 'b'}:safe"]
    assert (row["at_or_below"], row["within_10_percent"]) == (1, 2)
    with open(tmp_path / "b" / "config.json", "w") as f:  # 2 cells x 3 seeds are 6 runs, not 4
        json.dump(dict(seeds=3, seed=0), f)
    with pytest.raises(ValueError, match="2 cells x 3 seeds are 6"):
        paired_runs.load(f"{tmp_path / 'b'}:safe")
    with open(tmp_path / "a" / "config.json", "w") as f:  # another study seed: other initial designs
        json.dump(dict(seeds=2, seed=1), f)
    with open(tmp_path / "b" / "config.json", "w") as f:
        json.dump(dict(seeds=2, seed=0), f)
    with pytest.raises(ValueError, match="study seed 0, but .* is 1"):
        paired_runs.compare(f"{tmp_path / 'a'}:plain", [f"{tmp_path / 'b'}:safe"])
    os.remove(tmp_path / "b" / "config.json")
    with pytest.raises(ValueError, match="neither protocol.npz nor config.json"):
        paired_runs.load(f"{tmp_path / 'b'}:safe")


def test_figure_draws_from_the_npz_and_refuses_summary_folders(tmp_path, capsys):
    _run(tmp_path / "a", {"plain": [0.03] * 4})
    with np.load(tmp_path / "a" / "protocol.npz") as z:
        arrays = dict(z)
    failed = np.array([[0, 1, 0], [0, 0, 0], [1, 0, 0], [0, 0, 1]], bool)
    arrays.update({"plain/failed": failed, "plain/y": np.arange(12.0).reshape(4, 3),
                   "plain/tracking_error_m": np.full((4, 3), 0.05)})
    np.savez(tmp_path / "a" / "protocol.npz", **arrays)
    png = tmp_path / "f.png"
    assert paired_runs.main([f"{tmp_path / 'a'}:plain", f"{tmp_path / 'a'}:plain", "--figure", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    os.remove(tmp_path / "a" / "protocol.npz")  # a summary folder: pairs (config.json), draws nothing
    with open(tmp_path / "a" / "config.json", "w") as f:
        json.dump(dict(seeds=2, seed=0), f)
    capsys.readouterr()
    assert paired_runs.main([f"{tmp_path / 'a'}:plain", f"{tmp_path / 'a'}:plain", "--figure", str(png)]) == 2
    assert "has no protocol.npz" in capsys.readouterr().err


def test_batch_phase_variants_pair_at_equal_rounds(tmp_path, capsys):
    # a batch phase cut short (run --partial): its 4-D and safe variants pair against a protocol method
    _run(tmp_path / "a", {"plain": [0.030, 0.032, 0.040, 0.042]})
    os.makedirs(tmp_path / "b")
    res = dict(cells=CELLS, variants=[dict(q=16, best_tracking_error_m=[0.020, 0.022, 0.050, 0.052])],
               safe_variants=[dict(method="12d_stable:safe:q16", best_tracking_error_m=[0.029, 0.031, 0.041, 0.043])])
    with open(tmp_path / "b" / "batch.partial.json", "w") as f:
        json.dump(res, f)
    np.savez(tmp_path / "b" / "batch.partial.npz", cell_idx=np.array((0, 0, 1, 1)), seed_idx=np.array((0, 1, 0, 1)))
    out = paired_runs.compare(f"{tmp_path / 'a'}:plain", [f"{tmp_path / 'b'}:4d:q16", f"{tmp_path / 'b'}:12d_stable:safe:q16"])
    four, safe = out[f"{tmp_path / 'b'}:4d:q16"], out[f"{tmp_path / 'b'}:12d_stable:safe:q16"]
    assert four["paired_tracking_error_m"][0] == pytest.approx(0.0, abs=1e-12)  # -10, -10, +10, +10 mm
    assert (four["at_or_below"], four["within_10_percent"]) == (1, 1)
    assert safe["paired_tracking_error_m"][0] == pytest.approx(0.0, abs=1e-12)
    assert (safe["at_or_below"], safe["within_10_percent"]) == (1, 2)
    with pytest.raises(ValueError, match=r"no method 'safe'; it has \['12d_stable:safe:q16', '4d:q16'\]"):
        paired_runs.load(f"{tmp_path / 'b'}:safe")


def test_common_runs_pair_a_run_of_fewer_seeds_on_the_seeds_it_has(tmp_path, capsys):
    _run(tmp_path / "a", {"plain": [0.030, 0.032, 0.040, 0.042]})
    _run(tmp_path / "b", {"safe": [0.031, 0.038]}, cell_idx=(0, 1), seed_idx=(0, 0))  # seed 0 only
    assert paired_runs.main([f"{tmp_path / 'a'}:plain", f"{tmp_path / 'b'}:safe"]) == 2
    assert "--common-runs pairs on the runs both hold" in capsys.readouterr().err
    row = paired_runs.compare(f"{tmp_path / 'a'}:plain", [f"{tmp_path / 'b'}:safe"], common_runs=True)[
        f"{tmp_path / 'b'}:safe"]
    # against the reference's seed-0 runs 0.030 and 0.040: +1 mm and -2 mm
    assert row["runs"] == 2 and row["paired_tracking_error_m"][0] == pytest.approx(-0.5e-3, abs=1e-12)
    assert (row["at_or_below"], row["within_10_percent"]) == (1, 2)
    _run(tmp_path / "c", {"safe": [0.031]}, cell_idx=(0,), seed_idx=(5,))  # a seed the reference lacks
    with pytest.raises(ValueError, match=r"runs \(variant, seed\) \[\(0, 5\)\] are not among"):
        paired_runs.compare(f"{tmp_path / 'a'}:plain", [f"{tmp_path / 'c'}:safe"], common_runs=True)


def test_a_label_names_the_row_and_an_empty_one_is_refused(tmp_path):
    _run(tmp_path / "a", {"plain": [0.030, 0.032, 0.040, 0.042]})
    _run(tmp_path / "b", {"safe": [0.031, 0.033, 0.039, 0.041]})
    assert paired_runs.split_label(f"{tmp_path / 'b'}:safe") == (f"{tmp_path / 'b'}:safe", "b:safe")
    rows = paired_runs.compare(f"{tmp_path / 'a'}:plain", [f"{tmp_path / 'b'}:safe=delta 0.06"])
    assert list(rows) == ["delta 0.06"] and rows["delta 0.06"]["at_or_below"] == 1
    with pytest.raises(ValueError, match="label after '='"):
        paired_runs.load(f"{tmp_path / 'b'}:safe=")
    with pytest.raises(ValueError, match="share a label"):
        paired_runs.compare(f"{tmp_path / 'a'}:plain", [f"{tmp_path / 'b'}:safe=x", f"{tmp_path / 'b'}:safe=x"])
    odd = tmp_path / "lr=0.1"  # a folder name with '=' is still a folder
    _run(odd, {"safe": [0.031, 0.033, 0.039, 0.041]})
    assert paired_runs.split_label(f"{odd}:safe") == (f"{odd}:safe", "lr=0.1:safe")
    assert list(paired_runs.compare(f"{tmp_path / 'a'}:plain", [f"{odd}:safe"])) == [f"{odd}:safe"]
