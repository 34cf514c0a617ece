"""Durable logs of learning runs: `RunLog`, one JSON object per evaluation (`mjx-hexa learn`), and
`RoundLog`, one NPZ file per round of a lock-step study. Both are written from the driver's
on_round hook and read back as its replay.

RunLog: one JSON object per line, each line flushed and fsynced.

Line 1 is a header (format version, resolved config, backend); every later line is one finished
evaluation. A line that does not parse is never used: a bad *last* line (a write cut short by a
kill) raises `TruncatedLogError`, which the caller may repair explicitly by moving it aside; a bad
line anywhere else raises `CorruptLogError`. Evaluations logged twice (two processes that wrote one
log before the run folder was locked) raise `DuplicateEvaluationsError`, repaired by keeping the
first copy of each (`repair_duplicates`).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil

import jax
import numpy as np

from .driver import Checkpoint, state_leaves
from .objective import Observation

FORMAT_VERSION = 1
TIMING_KEYS = ("elapsed_s",)  # fields of an evaluation record that differ between two runs of one config
DEDUP_BACKUP = ".dup.bak"  # suffix of the copy `repair_duplicates` keeps of the log it rewrites


def device_info() -> dict:
    """The backend a log, result or benchmark was written on (a resume on another one cannot be
    bit-exact), and the versions of what computed it."""
    import importlib.metadata
    import platform

    import jax

    d = jax.devices()[0]
    info = dict(platform=d.platform, backend=jax.default_backend(),
                device_kind=getattr(d, "device_kind", str(d)), device_count=jax.device_count(),
                devices=[str(x) for x in jax.devices()], host_cpus=os.cpu_count(), jax=jax.__version__,
                python=platform.python_version(), host=platform.node())
    for package in ("jaxlib", "mujoco", "mujoco-mjx"):
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            info[package.replace("-", "_")] = importlib.metadata.version(package)
    return info


class CorruptLogError(ValueError):
    """The log cannot be trusted (a bad line before the end, a wrong header, a gap in indices)."""


class DuplicateEvaluationsError(CorruptLogError):
    """Some evaluations appear more than once, and keeping the first copy of each leaves 0..n-1."""

    def __init__(self, msg, path, duplicates):
        super().__init__(msg)
        self.path, self.duplicates = path, duplicates


class TruncatedLogError(CorruptLogError):
    """Only the last line is bad: typically a write cut short by a kill."""

    def __init__(self, msg, path, line_no, good_bytes):
        super().__init__(msg)
        self.path, self.line_no, self.good_bytes = path, line_no, good_bytes


def _fsync_dir(path):
    with contextlib.suppress(OSError):  # not every file system lets a folder be opened or synced
        fd = os.open(os.path.dirname(os.path.abspath(path)), os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write(path: str, data: str | bytes) -> None:
    """Write a whole file so that a reader sees the old or the new content, never a part (a
    temporary file, fsynced, renamed over `path`)."""
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path)


class RunLog:
    """Append-only JSONL writer. `append` returns only once the line is on disk."""

    def __init__(self, path: str, exclusive: bool = False):
        self.path = path
        flags = os.O_WRONLY | os.O_APPEND | os.O_CREAT | (os.O_EXCL if exclusive else 0)
        self._f = os.fdopen(os.open(path, flags, 0o644), "a", encoding="utf-8")

    def append(self, record: dict) -> None:
        self._f.write(json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n")
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self):
        self._f.close()


def create(path: str, header: dict) -> RunLog:
    """Start a new log with its header line. The file is created exclusively (O_EXCL): an existing
    log, or one another process creates at the same moment, raises FileExistsError."""
    log = RunLog(path, exclusive=True)
    log.append(dict(type="header", version=FORMAT_VERSION, **header))
    _fsync_dir(path)
    return log


def read(path: str) -> tuple[dict, list[dict]]:
    """(header, evaluation records) of a log, checked line by line.

    Raises:
      FileNotFoundError: no log.
      TruncatedLogError: the last line is incomplete or not valid JSON (nothing is dropped here).
      CorruptLogError: any other damage.
    """
    with open(path, "rb") as f:
        *lines, tail = f.read().split(b"\n")  # tail: the text after the last newline
    lines += [tail] if tail else []
    records, offset = [], 0
    for line_no, raw in enumerate(lines, start=1):
        last = line_no == len(lines)
        try:
            if last and tail:
                raise ValueError("no terminating newline")
            rec = json.loads(raw.decode("utf-8"))
            if not isinstance(rec, dict) or "type" not in rec:
                raise ValueError("not a log record")
        except (ValueError, UnicodeDecodeError) as e:
            what = f"{path}: line {line_no} is truncated or corrupt ({e})"
            if last and line_no > 1:
                raise TruncatedLogError(
                    what + "; the run was probably killed while writing it. It was NOT used. "
                    "Re-run with --repair-log to move that line aside and resume from the "
                    f"{line_no - 2} complete evaluations before it.", path, line_no, offset) from None
            raise CorruptLogError(what + "; refusing to resume from a damaged log") from None
        records.append(rec)
        offset += len(raw) + 1
    if not records or records[0].get("type") != "header":
        raise CorruptLogError(f"{path}: line 1 is not a log header")
    header = records[0]
    if header.get("version") != FORMAT_VERSION:
        raise CorruptLogError(f"{path}: log format version {header.get('version')!r}, "
                              f"this tool reads version {FORMAT_VERSION}")
    evals = records[1:]
    for j, rec in enumerate(evals):
        if rec.get("type") != "eval" or rec.get("index") != j:
            first, dups = _first_copies(evals)
            if dups and [r.get("index") for r in first] == list(range(len(first))):
                raise DuplicateEvaluationsError(
                    f"{path}: line {j + 2}: expected evaluation {j}, got #{rec.get('index')!r}: "
                    f"{len(dups)} evaluations are logged twice (two processes wrote this log). "
                    "Re-run with --repair-log to keep the first copy of each; the resume then "
                    "checks every kept point and PRNG key against the replay.", path, dups)
            raise CorruptLogError(f"{path}: line {j + 2}: expected evaluation {j}, got "
                                  f"{rec.get('type')!r} #{rec.get('index')!r}")
    return header, evals


def _first_copies(items, record=lambda item: item):
    """(first item of each evaluation index, in log order; the later copies) of log items, whose
    record is `record(item)`; records that are not evaluations count as first copies."""
    seen, first, dups = set(), [], []
    for item in items:
        rec = record(item)
        i = rec.get("index") if rec.get("type") == "eval" else None
        if i is not None and i in seen:
            dups.append(item)
        else:
            seen.add(i)
            first.append(item)
    return first, dups


def read_header(path: str) -> dict:
    """The header of a log, even when later lines are damaged (raises CorruptLogError if line 1 is)."""
    with open(path, "rb") as f:
        line = f.readline()
    try:
        header = json.loads(line.decode("utf-8"))
    except (ValueError, UnicodeDecodeError):
        header = None
    if not isinstance(header, dict) or header.get("type") != "header" or "config" not in header:
        raise CorruptLogError(f"{path}: line 1 is not a log header")
    return header


def history_record(rec: dict) -> dict:
    """A log record without its timing fields: what two runs of one config must agree on."""
    return {k: v for k, v in rec.items() if k not in TIMING_KEYS}


def repair_duplicates(err: DuplicateEvaluationsError) -> tuple[str, int]:
    """Keep the first copy of each evaluation of a log; later copies go to `<log>.duplicates`.

    The original is first copied to `<log>.dup.bak`. Returns (path of the saved copies, how many of them
    differ from the kept copy in more than timing). Nothing here trusts the kept lines: resuming
    replays them and checks every point and PRNG key."""
    shutil.copyfile(err.path, err.path + DEDUP_BACKUP)
    with open(err.path, "rb") as f:
        lines = [(line, json.loads(line.decode("utf-8"))) for line in f.read().split(b"\n") if line]
    kept, dropped = _first_copies(lines, record=lambda line: line[1])
    by_index = {rec.get("index"): rec for _, rec in kept if rec.get("type") == "eval"}
    differing = sum(history_record(rec) != history_record(by_index[rec["index"]]) for _, rec in dropped)
    dup_path = err.path + ".duplicates"
    atomic_write(dup_path, b"".join(line + b"\n" for line, _ in dropped))
    atomic_write(err.path, b"".join(line + b"\n" for line, _ in kept))
    return dup_path, differing


def repair_truncated_tail(err: TruncatedLogError) -> str:
    """Move the bad last line of a log aside (to `<log>.bad-tail`) and keep the complete lines.

    The original file is first copied to `<log>.bak`. Returns the path of the saved tail."""
    shutil.copyfile(err.path, err.path + ".bak")
    with open(err.path, "rb") as f:
        data = f.read()
    tail_path = err.path + ".bad-tail"
    atomic_write(tail_path, data[err.good_bytes:])
    atomic_write(err.path, data[: err.good_bytes])
    return tail_path


class RoundLog:
    """Durable per-round store of a lock-step run (the studies): folder/round_NNNN.npz holds every
    method's candidates and observations of one round, written atomically from the driver's
    on_round hook; `replay()` returns them as the driver's replay entries, so a study killed
    mid-phase resumes at its last finished round. folder/state.npz holds the states after the
    latest round (written after its round file), which `checkpoint()` returns, so that the resume
    restores those rounds instead of replaying them (a replayed round costs its GP fits and
    acquisition searches again). `meta` (JSON-ready: config, method names) must match the folder's.
    config_defaults: {name: default} of the config's fields: a folder written before a field
    existed lacks it in meta["config"], and matches while the field holds its default (a setting
    added later, left off, changes nothing of the stored rounds)."""

    def __init__(self, folder: str, meta: dict, config_defaults: dict | None = None):
        self.folder = folder
        os.makedirs(folder, exist_ok=True)
        path, text = os.path.join(folder, "meta.json"), json.dumps(meta, indent=1, sort_keys=True)
        if not os.path.exists(path):
            atomic_write(path, text.encode())
            return
        with open(path, encoding="utf-8") as f:
            stored = f.read()
        if stored != text and not same_meta(json.loads(stored), json.loads(text), config_defaults or {}):
            raise CorruptLogError(f"{folder}: rounds of another configuration; remove it or use --force")

    def _path(self, i):
        return os.path.join(self.folder, f"round_{i:04d}.npz")

    def append(self, rnd) -> None:
        """Save a driver Round (a replayed one is on disk already)."""
        if not rnd.replayed:
            arrays = {f"{m}/{k}": v for m, (x, o) in enumerate(zip(rnd.x, rnd.obs))
                      for k, v in _flat(dict(x=x, y=o.y, failed=o.failed, aux=o.aux)).items()}
            arrays["_seconds"] = np.float64(rnd.seconds)
            save_npz(self._path(rnd.index), arrays)
        if rnd.states is not None:  # a round replayed through the program has its states too
            save_npz(self._state_path, {"_rounds": np.int64(rnd.index + 1), **state_leaves(rnd.states)})

    @property
    def _state_path(self):
        return os.path.join(self.folder, "state.npz")

    def checkpoint(self):
        """The driver.Checkpoint of the states on disk, or None (none written, or one ahead of the
        round files, which a resume cannot trust)."""
        if not os.path.exists(self._state_path):
            return None
        with np.load(self._state_path) as z:
            rounds, leaves = int(z["_rounds"]), {k: z[k] for k in z.files if k != "_rounds"}
        if not os.path.exists(self._path(rounds - 1)):
            return None
        return Checkpoint(rounds, leaves)

    def _rounds(self):
        """The round files on disk, 0, 1, ... without gaps, each as {key: array}."""
        i = 0
        while os.path.exists(self._path(i)):
            with np.load(self._path(i)) as z:
                yield {k: z[k] for k in z.files}
            i += 1

    def replay(self) -> list:
        """[(per method: (x, Observation)), ...] of the rounds on disk, 0, 1, ... without gaps."""
        out = []
        for arrays in self._rounds():
            tree = _unflat({k: v for k, v in arrays.items() if not k.startswith("_")})
            out.append(tuple((d["x"], Observation(d["y"], d["failed"], d.get("aux", {})))  # no aux: no keys
                             for _, d in sorted(tree.items(), key=lambda kv: int(kv[0]))))
        return out

    def history(self) -> tuple:
        """Per method, the rounds on disk joined along the episodes: (x (R, n, d), Observation with
        (R, n) leaves, the round of each episode (n,)); () when there is none."""
        rounds = self.replay()
        out = []
        for j in range(len(rounds[0]) if rounds else 0):
            x, obs = jax.tree_util.tree_map(lambda *a: np.concatenate(a, 1), *[r[j] for r in rounds])
            sizes = [np.shape(r[j][1].y)[1] for r in rounds]
            out.append((x, obs, np.repeat(np.arange(len(rounds)), sizes)))
        return tuple(out)

    def seconds(self) -> list:
        """Wall seconds of each round on disk, 0, 1, ... as it ran (NaN for a file written before
        rounds stored their time)."""
        return [float(a["_seconds"]) if "_seconds" in a else float("nan") for a in self._rounds()]


def same_meta(stored: dict, meta: dict, defaults: dict) -> bool:
    """Whether stored results of `stored` meta (JSON-ready: config, ...) belong to `meta`: equal, or
    written before some of its config fields existed, each of which holds its default in `meta`
    (defaults: {field: default})."""
    return stored == meta or _older_meta_matches(stored, meta, defaults)


def _older_meta_matches(stored: dict, meta: dict, defaults: dict) -> bool:
    """Whether `stored` is `meta` written before some config fields existed: equal once the fields
    meta["config"] has and stored["config"] lacks are dropped, each of which holds its default."""
    config, old = meta.get("config"), stored.get("config")
    if not isinstance(config, dict) or not isinstance(old, dict):
        return False
    added = set(config) - set(old)
    defaults = json.loads(json.dumps(defaults))  # tuples as lists, as in meta
    if any(k not in defaults or config[k] != defaults[k] for k in added):
        return False
    return dict(stored, config=old) == dict(meta, config={k: v for k, v in config.items() if k not in added})


def save_npz(path, arrays):
    """Write {name: array} to path as an .npz, atomically (`atomic_write`)."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write(path, buf.getvalue())


def _flat(tree, prefix=""):
    out = {}
    for k, v in tree.items():
        out.update(_flat(v, f"{prefix}{k}/") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def _unflat(flat):
    out: dict = {}
    for key, v in flat.items():
        *path, leaf = key.split("/")
        node = out
        for p in path:
            node = node.setdefault(p, {})
        node[leaf] = v
    return out
