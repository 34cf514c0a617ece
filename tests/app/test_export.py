"""Gains export: the three forms hold the same gains, physical units follow to_physical, round trip."""

import json
import os
import re

import numpy as np
import pytest

import mjx_hexa as mh
from mjx_hexa.app import (
    cli,
    export_gains,
    gains_document,
    learn,
    load_gains,
    physical_gains,
    yaml_lite,
)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
J = mh.HexaParams().airframe_inertia_kgm2


def test_physical_units_of_known_values():
    p = physical_gains(mh.DEFAULT_GAINS, 2.0, (0.1, 0.2, 0.4))
    assert p["Kt_xx"] == 3.0 and p["Kv_z"] == 4.0  # N/m, N s/m: / mass
    assert p["Kr_yy"] == 15.0 and p["Kw_z"] == 1.25  # N m/rad, N m s/rad: / inertia
    assert physical_gains(mh.DEFAULT_GAINS, 2.0, (0.1, 0.2, 0.4), "si")["Kt_xx"] == 6.0


@pytest.mark.parametrize("fmt", ["yaml", "json", "ros2"])
def test_export_round_trips(fake_run, fmt, tmp_path):
    path = export_gains(fake_run, fmt, out=str(tmp_path / f"g.{fmt}"))
    back = load_gains(path)
    with open(os.path.join(fake_run, "result.json")) as f:
        best = json.load(f)["best_gains"]
    np.testing.assert_array_equal(back["learned"], best)  # bit-exact through the text form
    want = np.concatenate([np.asarray(v) for v in mh.to_physical(np.asarray(best), 1.84, J)])
    np.testing.assert_allclose(back["physical"], want, rtol=1e-12)
    assert back["mass_kg"] == 1.84 and back["inertia_kgm2"] == list(J)
    assert back["parameterisation"] == "source"


def test_ros2_file_is_a_ros2_parameter_file(fake_run):
    text = export_gains(fake_run, "ros2", out="-", node_name="my_controller")
    doc = yaml_lite.load(text)
    assert list(doc) == ["my_controller"] and list(doc["my_controller"]) == ["ros__parameters"]
    p = doc["my_controller"]["ros__parameters"]
    for n in mh.GAIN_NAMES:
        assert isinstance(p[n.lower()], float)
    assert p["units"] == {"kt": "N/m", "kr": "N m/rad", "kw": "N m s/rad", "kv": "N s/m"}
    assert p["surface"] == "glass" and p["task"]["shape"] == "circle"

    def leaves(d):
        for v in d.values():
            yield from (leaves(v) if isinstance(v, dict) else [v])
    assert None not in list(leaves(p))  # ROS 2 parameters cannot be null
    for line in text.splitlines():  # names ROS 2 accepts; floats that YAML 1.1 also reads as floats
        if line.strip() and not line.startswith("#"):
            key, _, value = line.strip().partition(":")
            assert re.fullmatch(r"[a-z_][a-z0-9_]*", key) or key == "ros__parameters", key
            for tok in re.findall(r"-?\d[\d.e+-]*", value):
                assert "." in tok or "e" not in tok, tok


def test_yaml_subset_round_trips():
    doc = {"a": {"b": 1e-05, "c": -2.5, "d": 3, "e": [1.0, 2e+20, -0.0], "empty": {}},
           "s": 'with "quotes", colons: and # hash', "t": True, "f": False, "n": None,
           "big": 123456789012.0, "tiny": 5e-324, "names": ["x", "y, z"]}
    text = yaml_lite.dump(doc)
    assert "1.0e-05" in text and "2.0e+20" in text
    assert yaml_lite.load(text) == doc


def test_model_mismatch_is_what_the_export_scales_by(tmp_path, fake_objective, make_fake_config):
    scene = mh.make_scene(controller=mh.ControllerModel(mass_kg=2.5, inertia_kgm2=(0.1, 0.1, 0.2)))
    out = str(tmp_path / "mm")
    learn.learn(make_fake_config(out), objective=fake_objective(make_fake_config(out)), scene=scene,
                show_progress="never", echo=None)
    doc = gains_document(out)
    assert doc["scaled_by"]["mass_kg"] == 2.5 and doc["scaled_by"]["inertia_kgm2"] == [0.1, 0.1, 0.2]
    assert doc["airframe"]["total_mass_kg"] == pytest.approx(1.84)  # the simulated drone
    assert doc["physical"]["Kt_xx"] == doc["learned"]["Kt_xx"] / 2.5
    assert doc["physical"]["Kr_zz"] == doc["learned"]["Kr_zz"] / 0.2


def test_export_command_line(fake_run, tmp_path, capsys):
    assert cli.main(["export", fake_run, "--format", "ros2", "--out", "-"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("# Best gains") and "  ros__parameters:\n    kt_xx: " in out
    assert cli.main(["export", fake_run, "--format", "json", "--out", str(tmp_path / "g.json")]) == 0
    assert json.load(open(tmp_path / "g.json"))["format"] == "mjx-hexa gains v1"
    assert cli.main(["export", str(tmp_path)]) == 2
    assert "RUN_DIR" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        cli.main(["export", fake_run, "--format", "xml"])
    assert e.value.code == 2


def test_a_study_is_not_exported():
    with pytest.raises(ValueError, match="is a study; export reads a learn run"):
        gains_document(os.path.join(ROOT, "docs", "examples", "study_tiny"))


def test_committed_ros2_example_is_what_export_writes(monkeypatch):
    monkeypatch.chdir(ROOT)
    text = export_gains(os.path.join("docs", "examples", "learn_fast_run"), "ros2", out="-")
    with open(os.path.join("docs", "examples", "learn_fast_gains_ros2.yaml")) as f:
        assert f.read() == text
