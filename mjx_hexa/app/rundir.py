"""What a results folder holds, read without side effects: a `learn` run or a hexarotor study.

Both may be read while they are being written: a log line that is not complete yet is left out, a
file that does not exist yet is None.
"""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np

from ..learning import runlog
from . import learn as L

BEST_TRACE = "best_trace.npz"
STUDY_PROGRESS = "progress.json"
STUDY_PHASES = ("baselines", "protocol", "batch", "robust", "gradient")


class NotARunError(ValueError):
    """The folder is neither a learn run nor a hexarotor study."""


def _json(path):
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        return None
    except ValueError:  # being replaced right now (writers use os.replace, so rare): try later
        return None


def _npz(path):
    if not os.path.exists(path):
        return None
    try:
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError):
        return None


def read_log_lenient(path: str) -> tuple[dict | None, list[dict]]:
    """(header, evaluation records) of a log that may be growing: a last line without its newline
    (a write in flight) is skipped; any other damage raises runlog.CorruptLogError."""
    try:
        return runlog.read(path)
    except runlog.TruncatedLogError as err:
        with open(path, "rb") as f:
            good = f.read(err.good_bytes)
        lines = [json.loads(s) for s in good.decode("utf-8").splitlines() if s.strip()]
        return lines[0], lines[1:]
    except FileNotFoundError:
        return None, []
    except runlog.CorruptLogError:
        with open(path, "rb") as f:
            if b"\n" not in f.read():  # the header line itself is being written
                return None, []
        raise


@dataclasses.dataclass
class LearnRun:
    """A `mjx-hexa learn` folder: header and records of log.jsonl, result.json (None while running),
    the resolved config, and the recorded episode of the best gains (None if not recorded)."""

    path: str
    header: dict
    records: list
    result: dict | None
    config: dict
    best_trace: dict | None

    @property
    def finished(self) -> bool:
        return self.result is not None


@dataclasses.dataclass
class Study:
    """A hexarotor study folder: its config.json, the result JSON of every finished phase, the NPZ
    arrays beside them, and progress.json (None for a study written before live reports)."""

    path: str
    config: dict
    phases: dict
    arrays: dict
    progress: dict | None

    @property
    def finished(self) -> bool:
        return self.progress is None or bool(self.progress.get("finished"))


def read_run(path: str) -> LearnRun | Study:
    """Read a learn run (log.jsonl) or a hexarotor study (config.json with its study fields)."""
    if not os.path.isdir(path):
        raise NotARunError(f"RUN_DIR: {path} is not a folder")
    log_path = os.path.join(path, L.LOG_NAME)
    if os.path.exists(log_path):
        header, records = read_log_lenient(log_path)
        if header is None:
            raise NotARunError(f"RUN_DIR: {log_path} has no header line yet")
        config = _json(os.path.join(path, "config.json")) or header["config"]
        return LearnRun(path=path, header=header, records=records,
                        result=_json(os.path.join(path, "result.json")), config=config,
                        best_trace=_npz(os.path.join(path, BEST_TRACE)))
    config = _json(os.path.join(path, "config.json"))
    if isinstance(config, dict) and "ablations" in config and "batch_q" in config:
        phases = {p: _json(os.path.join(path, f"{p}.json")) for p in STUDY_PHASES}
        arrays = {n: _npz(os.path.join(path, f"{n}.npz"))
                  for n in ("protocol", "batch", "robust", "baseline_traces", "learned_traces")}
        return Study(path=path, config=config, phases={k: v for k, v in phases.items() if v},
                     arrays={k: v for k, v in arrays.items() if v is not None},
                     progress=_json(os.path.join(path, STUDY_PROGRESS)))
    raise NotARunError(f"RUN_DIR: {path} holds neither a learn run ({L.LOG_NAME}) nor a hexarotor "
                       "study (config.json of experiments/hexarotor/run.py)")
