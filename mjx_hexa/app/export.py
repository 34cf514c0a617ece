"""The best gains of a learn run as a file for the real controller: YAML, JSON or a ROS 2 parameter file.

Every form carries the 12 gains by name in the learned parameterisation and in physical units, the
mass and inertia they were scaled by, the task and the surface. `load_gains` reads any of them back.
"""

from __future__ import annotations

import json
import os

import numpy as np

from ..sim.gains import GAIN_NAMES, to_physical
from ..sim.model import HexaParams
from . import yaml_lite
from .rundir import LearnRun, Study, read_run

FORMATS = ("yaml", "json", "ros2")
DEFAULT_NODE = "hexa_impedance_controller"
# Unit of each gain group in physical form, keyed by the name's first two letters.
UNITS = {"Kt": "N/m", "Kr": "N m/rad", "Kw": "N m s/rad", "Kv": "N s/m"}
DEFAULT_FILE = {"yaml": "gains.yaml", "json": "gains.json", "ros2": "gains_ros2.yaml"}


def physical_gains(gains, mass_kg: float, inertia_kgm2, parameterisation: str = "source") -> dict:
    """{name: value} of the 12 gains in physical units (see `UNITS`), via `gains.to_physical`."""
    kt, kr, kw, kv = (np.asarray(v, np.float64) for v in
                      to_physical(np.asarray(gains, np.float64), float(mass_kg),
                                  tuple(float(v) for v in inertia_kgm2), parameterisation))
    flat = np.concatenate([kt, kr, kw, kv])
    return {n: float(v) for n, v in zip(GAIN_NAMES, flat)}


def controller_of(run: LearnRun) -> tuple[dict, str]:
    """(controller record, where it came from): the mass/inertia the run's controller assumed.

    Runs logged before the airframe was recorded used the default HexaParams."""
    for src, rec in (("result.json", run.result), ("log.jsonl header", run.header)):
        if rec and "controller" in rec:
            return rec["controller"], src
    p = HexaParams()
    return (dict(mass_kg=p.total_mass_kg, inertia_kgm2=list(p.airframe_inertia_kgm2),
                 parameterisation="source"), "HexaParams() defaults (run predates airframe records)")


def best_of(run: LearnRun) -> dict:
    """Best evaluation of a run: from result.json when finished, else the best logged so far."""
    if run.result is not None:
        i = run.result["best_index"]
    else:
        ok = [(r["reward"], r["index"]) for r in run.records if not r["failed"] and r["reward"] is not None]
        if not ok:
            raise ValueError(f"RUN_DIR: {run.path} has no successful evaluation yet")
        i = max(ok)[1]
    return run.records[i]


def gains_document(run_dir: str) -> dict:
    """The export of a learn run's best gains as a plain dict (what the yaml and json forms hold)."""
    run = read_run(run_dir)
    if isinstance(run, Study):
        raise ValueError(f"RUN_DIR: {run_dir} is a study; export reads a learn run (log.jsonl), "
                         "e.g. one made with `mjx-hexa learn`")
    rec = best_of(run)
    ctrl, source = controller_of(run)
    param = ctrl.get("parameterisation", "source")
    phys = physical_gains(rec["gains"], ctrl["mass_kg"], ctrl["inertia_kgm2"], param)
    learned_names = run.header.get("gain_names_learned", [])
    airframe = (run.result or run.header).get("airframe") or {}
    return dict(
        format="mjx-hexa gains v1",
        gain_names=list(GAIN_NAMES),
        parameterisation=param,
        learned=dict(zip(GAIN_NAMES, (float(v) for v in rec["gains"]))),
        learned_dims=dict(zip(learned_names, (float(v) for v in rec["x"]))),
        physical=phys,
        units={n: UNITS[n[:2]] for n in GAIN_NAMES},
        scaled_by=dict(mass_kg=float(ctrl["mass_kg"]),
                       inertia_kgm2=[float(v) for v in ctrl["inertia_kgm2"]], source=source),
        airframe=dict(total_mass_kg=airframe.get("total_mass_kg"),
                      inertia_kgm2=airframe.get("airframe_inertia_kgm2"),
                      tool_length_m=airframe.get("tool_length_m"),
                      thrust_max_n=airframe.get("thrust_max_n")),
        task={k: v for k, v in rec["task"].items()},
        surface=rec["task"].get("surface"),
        run=dict(dir=os.path.normpath(run_dir), evaluation=int(rec["index"]),
                 reward=rec["reward"], tracking_error_m=rec["metrics"]["tracking_error_m"],
                 evaluations=len(run.records), finished=run.finished,
                 seed=run.config.get("run", {}).get("seed")),
    )


def _ros_name(name: str) -> str:
    return name.lower()


def ros2_document(doc: dict, node_name: str = DEFAULT_NODE) -> dict:
    """ROS 2 parameter-file layout `{node: {ros__parameters: ...}}`: the physical gains as top-level
    parameters (kt_xx ... kv_z), the learned ones and the scaling under namespaces. ROS 2 parameters
    cannot be null, so unknown values are left out."""
    def clean(d):
        return {k: (clean(v) if isinstance(v, dict) else v) for k, v in d.items() if v is not None}

    params = {_ros_name(n): v for n, v in doc["physical"].items()}
    params["units"] = {g.lower(): u for g, u in UNITS.items()}
    params["learned"] = {_ros_name(n): v for n, v in doc["learned"].items()}
    params["parameterisation"] = doc["parameterisation"]
    params["scaled_by"] = dict(mass_kg=doc["scaled_by"]["mass_kg"],
                               inertia_kgm2=doc["scaled_by"]["inertia_kgm2"])
    params["task"] = {k: v for k, v in doc["task"].items() if k != "surface"}
    params["surface"] = str(doc["surface"])
    params["source"] = dict(run_dir=doc["run"]["dir"], evaluation=doc["run"]["evaluation"],
                            reward=doc["run"]["reward"],
                            tracking_error_m=doc["run"]["tracking_error_m"])
    return {node_name: {"ros__parameters": clean(params)}}


def export_gains(run_dir: str, fmt: str = "yaml", out: str | None = None,
                 node_name: str = DEFAULT_NODE) -> str:
    """Write the best gains of a learn run; returns the path written ("-": the text is returned
    and nothing is written). Default file: RUN_DIR/gains.yaml, gains.json or gains_ros2.yaml."""
    if fmt not in FORMATS:
        raise ValueError(f"--format: allowed {list(FORMATS)}, got {fmt!r}")
    doc = gains_document(run_dir)
    header = (f"# Best gains of the mjx-hexa learn run {doc['run']['dir']} (evaluation "
              f"{doc['run']['evaluation']}); physical = learned / controller mass (Kt, Kv) or "
              "inertia (Kr, Kw).\n")
    if fmt == "json":
        text = json.dumps(doc, indent=1) + "\n"
    elif fmt == "yaml":
        text = header + yaml_lite.dump(doc)
    else:
        text = header + yaml_lite.dump(ros2_document(doc, node_name))
    if out == "-":
        return text
    out = out or os.path.join(run_dir, DEFAULT_FILE[fmt])
    with open(out, "w", encoding="utf-8") as f:
        f.write(text)
    return out


def load_gains(path: str) -> dict:
    """Read an export back: {"learned": (12,) array, "physical": (12,) array, "mass_kg", "inertia_kgm2",
    "parameterisation"}, whichever of the three forms the file is."""
    with open(path, encoding="utf-8") as f:
        text = f.read()
    doc = json.loads(text) if text.lstrip().startswith("{") else yaml_lite.load(text)
    if "learned" not in doc:  # ROS 2 layout: {node: {ros__parameters: ...}}
        (node,) = doc.values()
        p = node["ros__parameters"]
        return dict(learned=np.array([p["learned"][_ros_name(n)] for n in GAIN_NAMES]),
                    physical=np.array([p[_ros_name(n)] for n in GAIN_NAMES]),
                    mass_kg=p["scaled_by"]["mass_kg"], inertia_kgm2=p["scaled_by"]["inertia_kgm2"],
                    parameterisation=p["parameterisation"])
    return dict(learned=np.array([doc["learned"][n] for n in GAIN_NAMES]), physical=np.array([doc["physical"][n] for n in GAIN_NAMES]),
                mass_kg=doc["scaled_by"]["mass_kg"], inertia_kgm2=doc["scaled_by"]["inertia_kgm2"],
                parameterisation=doc["parameterisation"])
