"""The driver's round programs kept on disk as traced StableHLO (`jax.export`), so that a second
process with the same methods, shapes and code skips tracing them.

Why: with the persistent compilation cache warm (mjx_hexa.app.compile_cache), what was left of a
learn's start was mostly tracing its two round programs (the episode, the GP fit and the
acquisition): 4.4 s on the 2-core CPU, 6.4-6.9 s on an H100 host (docs/latency.md, "The final
code on the GPU, and the warm start"). A stored program is deserialized in milliseconds and its
executable then comes from the compilation cache.

A program is stored under the SHA-256 of a canonical encoding of everything that determines its
trace:
- the methods: their dataclass fields, recursively, but those a class names in its DATA_DEFAULTS
  (`gp_jax.BOConfig.acq_param`, `SafeSearchConfig.delta` and `box_frac`: only the defaults of
  the live values the states carry, which the round programs take as data, so that a sweep
  over them reuses one stored program); numbers, strings, tuples, dicts, enums,
  NumPy arrays (by content), partials, and module-level functions by name. Only dataclasses and
  functions defined in this project's packages (mjx_hexa, gp_jax) are encoded, because only their
  code is in the key; a method holding anything else (a user's own objective class, a lambda, a
  closure) is `Unstorable` and its programs are traced as before, unless the store is told its
  module (`ProgramStore(modules=...)`: name every module whose code the objective runs);
- the arguments' tree structure (every node's type, arity and static data, e.g. MJX's model
  constants by value) and their leaves' shapes, dtypes and weak types;
- the source of every .py file of mjx_hexa, gp_jax and the named modules, and the versions of
  jax, jaxlib (and its CUDA plugins), mujoco, mujoco-mjx, numpy, scipy, ml_dtypes, opt_einsum and
  Python. A file changed after mjx_hexa and gp_jax were imported is refused (`Unstorable`): the
  process may run other code than the file now holds;
- the platform lowered for, JAX's trace settings (the tuple JAX's own trace cache keys on: x64,
  matmul precision, the PRNG's implementation and partitioning, ...), and
  `mjx_hexa.sim.small`'s forced form.
A change to any of these gives another key, so a stored program is never reused for another
trace (`tests/learning/test_program_store.py`). The folder keeps the `max_entries` (64) most
recently used entries. Files are written atomically (a temporary file, then a rename), so
concurrent writers of one key leave one whole file; the driver warns and goes on when the folder
cannot be written. A file that cannot be read or deserialized (truncated, another format) is a
miss and is overwritten. The folder is a cache: deleting it costs one trace a program.

The files are pickles (the exported bytes and the ShapeDtypeStruct trees of what a round is told
and returns): load them only from a folder you trust, as JAX's own compilation cache.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import hashlib
import os
import pickle
import sys
import tempfile
import time
import types

import jax
import numpy as np

FORMAT = 1  # bump when the stored entry's layout changes
_FIELDS = {"programs", "outputs", "templates", "like"}  # what the driver stores in an entry
_PACKAGES = ("mjx_hexa", "gp_jax")


class Unstorable(TypeError):
    """A method or argument whose value cannot be encoded into a program key."""


def _in(module: str | None, own: tuple) -> bool:
    module = module or ""
    return any(module == m or module.startswith(m + ".") for m in own)


def _encode(obj, out: list, own: tuple = _PACKAGES) -> None:
    """Append a canonical, process-independent encoding of obj to out (raises Unstorable). own:
    the modules (or packages) whose dataclasses and functions may be encoded."""
    enc = lambda v: _encode(v, out, own)  # noqa: E731
    if obj is None or isinstance(obj, (bool, int, float, complex, str, bytes)):
        out.append(f"{type(obj).__name__}:{obj!r}")
    elif isinstance(obj, enum.Enum):
        out.append(f"enum:{type(obj).__module__}.{type(obj).__qualname__}.{obj.name}")
    elif isinstance(obj, np.generic):
        out.append(f"np:{obj.dtype}:{obj.item()!r}")
    elif isinstance(obj, np.dtype):
        out.append(f"dtype:{obj}")
    elif isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        out.append(f"array:{a.dtype}:{a.shape}:{hashlib.sha256(a.tobytes()).hexdigest()}")
    elif isinstance(obj, jax.ShapeDtypeStruct):
        out.append(f"aval:{obj.dtype}:{obj.shape}:{getattr(obj, 'weak_type', False)}")
    elif isinstance(obj, jax.Array):  # a concrete array held by a method: by value
        enc(np.asarray(obj))
    elif isinstance(obj, (tuple, list)):
        out.append(f"{type(obj).__name__}[{len(obj)}")
        for v in obj:
            enc(v)
        out.append("]")
    elif isinstance(obj, dict):
        out.append(f"dict[{len(obj)}")
        for k in sorted(obj, key=repr):
            enc(k)
            enc(obj[k])
        out.append("]")
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type) and _in(type(obj).__module__, own):
        out.append(f"dc:{type(obj).__module__}.{type(obj).__qualname__}")
        skip = getattr(type(obj), "DATA_DEFAULTS", ())
        for f in dataclasses.fields(obj):
            if f.name not in skip:
                out.append(f.name)
                enc(getattr(obj, f.name))
    elif (isinstance(obj, types.FunctionType) and _in(obj.__module__, own) and "<" not in obj.__qualname__
          and not obj.__closure__):  # a module-level function of this project: by name (its code is keyed)
        out.append(f"fn:{obj.__module__}.{obj.__qualname__}")
    elif isinstance(obj, functools.partial):
        out.append("partial")
        enc((obj.func, obj.args, obj.keywords))
    elif type(obj).__name__ == "_NumPyArrayHashWrapper" and isinstance(getattr(obj, "array", None), np.ndarray):
        enc(obj.array)  # MJX's hashable wrapper of a model constant in its tree's static data
    else:
        raise Unstorable(f"cannot key a program on a {type(obj).__module__}.{type(obj).__qualname__} "
                         "(only plain values, NumPy arrays, and dataclasses and module-level functions "
                         f"of {', '.join(own)})")


def _encode_tree(treedef, out: list, own: tuple) -> None:
    """The tree structure: each node's type, its static data and its children, depth first."""
    node = treedef.node_data()
    if node is None:  # a leaf
        out.append("*")
        return
    kind, data = node
    children = treedef.children()
    out.append(f"node:{kind.__module__}.{kind.__qualname__}:{len(children)}")
    _encode(data, out, own)
    for child in children:
        _encode_tree(child, out, own)


_DISTRIBUTIONS = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "scipy", "ml_dtypes", "opt_einsum",
                  "jax-cuda12-plugin", "jax-cuda12-pjrt", "jax-cuda13-plugin", "jax-cuda13-pjrt")


def _source_files(modules: tuple) -> list[str]:
    """The .py files of `modules` (all of a package's), sorted; Unstorable when one has no file."""
    import importlib

    files = []
    for name in modules:
        try:
            mod = importlib.import_module(name)
        except ImportError as err:
            raise Unstorable(f"module {name} cannot be imported to key programs on: {err}") from None
        path = getattr(mod, "__file__", None)
        if path is None:
            raise Unstorable(f"module {name} has no source file to key programs on")
        if os.path.basename(path) == "__init__.py":  # a package: all of it
            for folder, dirs, names in os.walk(os.path.dirname(path)):
                dirs.sort()
                files += [os.path.join(folder, f) for f in sorted(names) if f.endswith(".py")]
        else:
            files.append(path)
    return files


def _imported_at() -> float:
    """The earliest import time of this project's packages (their IMPORTED_AT)."""
    return min(getattr(sys.modules.get(p), "IMPORTED_AT", float("inf")) for p in _PACKAGES)


def source_digest(modules: tuple = _PACKAGES) -> str:
    """SHA-256 of the source of `modules` (every .py file of a package, path and contents) and of
    the versions of the libraries that trace or lower the programs (jax, jaxlib and its plugins,
    mujoco, mujoco-mjx, numpy, scipy, ...) and of Python. Unstorable when a file changed after this
    project's packages were imported: this process may run other code than the files hold."""
    files = _source_files(modules)
    since = _imported_at()
    for path in files:
        if os.stat(path).st_mtime > since:
            raise Unstorable(f"{path} changed after mjx_hexa/gp_jax were imported: the code this process "
                             "runs may not be the file's (restart the process to store its programs)")
    return _digest(tuple(modules), tuple(files), tuple(os.stat(f).st_mtime_ns for f in files))


@functools.cache
def _digest(modules: tuple, files: tuple, mtimes: tuple) -> str:
    import importlib.metadata as md

    h = hashlib.sha256()
    for path in files:
        h.update(path.encode())
        with open(path, "rb") as f:
            h.update(f.read())
    for dist in _DISTRIBUTIONS:
        try:
            h.update(f"{dist}={md.version(dist)}".encode())
        except md.PackageNotFoundError:
            h.update(f"{dist}=absent".encode())
    h.update(sys.version.encode())
    return h.hexdigest()


def _trace_settings() -> tuple[str, ...]:
    """JAX's settings that its own trace cache keys on (x64, matmul precision, the PRNG
    implementation and partitioning, ...), as stable strings; Unstorable when one has none."""
    try:
        from jax._src import config as jax_config  # the tuple jit's trace cache keys on

        values = jax_config.trace_context()
    except (ImportError, AttributeError):  # another JAX: the settings known to change a trace
        values = tuple(jax.config.read(n) for n in (
            "jax_enable_x64", "jax_default_matmul_precision", "jax_threefry_partitionable",
            "jax_default_prng_impl", "jax_random_seed_offset", "jax_use_high_dynamic_range_gumbel",
            "jax_softmax_custom_jvp"))
    return tuple(_stable_repr(v) for v in values)


def _stable_repr(v) -> str:
    """repr(v) without what varies between processes: sets sorted, objects without a value repr
    (e.g. JAX's axis environment) by their slots or attributes; Unstorable when neither helps."""
    if isinstance(v, (set, frozenset)):
        return f"{type(v).__name__}({sorted(map(_stable_repr, v))})"
    r = repr(v)
    if " at 0x" not in r:
        return r
    slots = [n for n in getattr(type(v), "__slots__", ()) if n != "__weakref__"]
    attrs = {n: getattr(v, n) for n in slots if hasattr(v, n)} if slots else dict(getattr(v, "__dict__", {}))
    if not attrs:
        raise Unstorable(f"a JAX setting of the trace context ({type(v).__qualname__}) has no stable value "
                         "to key programs on")
    return f"{type(v).__qualname__}({', '.join(f'{k}={_stable_repr(a)}' for k, a in sorted(attrs.items()))})"


class ProgramStore:
    """A folder of stored round programs. modules: further modules (or packages) whose
    dataclasses and module-level functions a method may hold, e.g. the module of your own
    objective class; their source is keyed as this project's is."""

    def __init__(self, folder, modules: tuple[str, ...] = (), max_entries: int = 64):
        if max_entries < 1:
            raise ValueError(f"max_entries: must be >= 1, got {max_entries}")
        self.folder = os.fspath(folder)
        self.modules = _PACKAGES + tuple(m for m in modules if m not in _PACKAGES)
        self.max_entries = max_entries

    def key(self, name: str, methods, args, platform: str) -> str:
        """The key of the program `name` of `methods` on `args` (a pytree of arrays or
        ShapeDtypeStructs) lowered for `platform`; raises Unstorable."""
        from mjx_hexa.sim import small

        leaves, treedef = jax.tree_util.tree_flatten(args)
        parts = [f"format:{FORMAT}", f"name:{name}", f"platform:{platform}",
                 f"source:{source_digest(self.modules)}", f"small:{small.forced()}",
                 *_trace_settings()]  # x64, matmul precision, the PRNG, ...
        _encode(methods, parts, self.modules)
        _encode_tree(treedef, parts, self.modules)
        for leaf in leaves:
            dtype = np.dtype(leaf.dtype) if hasattr(leaf, "dtype") else np.result_type(leaf)
            parts.append(f"leaf:{dtype}:{tuple(np.shape(leaf))}:{getattr(leaf, 'weak_type', False)}")
        return hashlib.sha256("\x1f".join(parts).encode()).hexdigest()

    def _path(self, key: str) -> str:
        return os.path.join(self.folder, f"{key}.pkl")

    def load(self, key: str):
        """The entry saved under key, or None (none saved, or unreadable)."""
        try:
            with open(self._path(key), "rb") as f:
                entry = pickle.load(f)
        except FileNotFoundError:
            return None
        except Exception:  # noqa: BLE001  (truncated or of another layout: a miss, overwritten later)
            return None
        if not isinstance(entry, dict) or entry.get("format") != FORMAT or not _FIELDS <= entry.keys():
            return None
        try:
            os.utime(self._path(key))  # used now: the last to be evicted
        except OSError:
            pass
        return entry

    def save(self, key: str, entry: dict) -> None:
        """Write entry under key atomically (a temporary file, then a rename)."""
        os.makedirs(self.folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.folder, prefix=".tmp-", suffix=".pkl")
        try:
            with os.fdopen(fd, "wb") as f:
                pickle.dump(dict(entry, format=FORMAT), f, protocol=pickle.HIGHEST_PROTOCOL)
            os.replace(tmp, self._path(key))
        except BaseException:
            if os.path.exists(tmp):
                os.remove(tmp)
            raise
        self._evict()

    def _evict(self) -> None:
        """Keep the max_entries most recently used entries (each code change makes new keys), and
        remove the temporary files of writers killed more than an hour ago."""
        entries, stale, hour_ago = [], [], time.time() - 3600.0
        for name in os.listdir(self.folder):
            try:
                mtime = os.stat(os.path.join(self.folder, name)).st_mtime
            except OSError:  # removed by another process meanwhile
                continue
            if name.startswith(".tmp-"):
                if mtime < hour_ago:
                    stale.append(name)
            elif name.endswith(".pkl"):
                entries.append((mtime, name))
        entries.sort()
        for name in stale + [n for _, n in entries[: max(0, len(entries) - self.max_entries)]]:
            try:
                os.remove(os.path.join(self.folder, name))
            except OSError:
                pass

    def __repr__(self):
        return f"ProgramStore({self.folder!r})"
