"""Run configuration of the `mjx-hexa` tool: a TOML file of sections, flag overrides, validation that
names the field, and the resolved config written back as TOML and JSON.

The BO keys of [learn] are the fields of `gp_jax.BOConfig` (its defaults, its validation); only the
learning run's own keys (space, bounds, first_point_default) are defined here. Likewise [safe] holds
`gp_jax.safe_search.SafeSearchConfig`'s fields (its defaults, its validation), `enabled`, which
makes the run's learner the safe one (`learning.driver.Method` kind "safe"), and `gradient_start`
and `gradient_lr`, its gradient start (SAFE_OWN_KEYS).
"""

from __future__ import annotations

import copy
import functools
import json
import math
import tomllib
from typing import Any

from gp_jax import bo, safe_search
from gp_jax.validation import FieldError

from ..sim.gains import GAIN_BOUNDS, NUM_GAINS, SEARCH_SPACES
from ..sim.model import FRICTION_PRESETS
from ..sim.rollout import PHYSICS
from ..sim.task import PHASES, SHAPES


class ConfigError(ValueError):
    """A bad config value; the message names the field (`section.key`)."""


# BOConfig fields that a [learn] section does not set: the search space gives dims, and the reward
# gives the failure score (`sim.rewards.FAILURE_REWARD`).
BO_NOT_IN_CONFIG = ("dims", "failure_value")
BO_KEYS = tuple(bo.settings(exclude=BO_NOT_IN_CONFIG))
SAFE_KEYS = tuple(safe_search.settings())
# [safe]'s keys of the tool's own, beside SafeSearchConfig's fields: the learner is the safe one,
# and its gradient start (`learn._gradient_start`).
SAFE_OWN_KEYS = ("enabled", "gradient_start", "gradient_lr")


def _lists(settings: dict) -> dict:
    """Settings as TOML and JSON hold them: tuples as lists."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()}


# Every key the tool reads, with its default. None means "not set" (left out of the written TOML).
# A key's type is its default's; of a key whose default is None, float if it has a range (`_RANGES`),
# a string if it has choices (`_CHOICES`), else a list.
DEFAULTS: dict[str, dict[str, Any]] = {
    "run": dict(seed=0, out="results/mjx-hexa/run", name="run"),
    "task": dict(shape="circle", surface="glass", preset="fast", radius_m=None, speed_mps=None,
                 depth_m=None, center_y_m=None, center_z_m=None),
    # EpisodeSpec fields; trace_s defaults to the length of the task's path.
    # phases: settle/ramp/hold durations (task.PHASES); not set = those of task.preset.
    "episode": dict(phases=None, trace_s=None, settle_s=None, ramp_s=None, hold_s=None,
                    control_decimation=1, max_no_contact_s=None, max_saturation_s=None),
    "gains": dict(base="default", values=None),
    "learn": dict(space="4d", bounds=None, first_point_default=True,
                  **_lists(bo.settings(exclude=BO_NOT_IN_CONFIG))),
    # enabled: learn with the safe method (GP on the reward and on the episode's safety margin).
    # gradient_start = k: the first k initial-design points are an exact gradient ascent path from
    # the first initial point (the default gains), Adam at gradient_lr in log space
    # (learning.ascent.start_design); 0: off.
    "safe": dict(enabled=False, gradient_start=0, gradient_lr=0.08, **_lists(safe_search.settings())),
    # cpu_max_batch: rounds of at most this many episodes run on the CPU backend when the default
    # backend is an accelerator (sim.placement; 0: never). physics: "mjx" (mjx.step, the reference)
    # or "fused" (sim/fused.py: the same physics written out for this scene, no solver loop).
    "evaluate": dict(chunk_size=1024, max_batch=1_000_000, figure=True, cpu_max_batch=16, physics="mjx"),
    "render": dict(width=480, height=360, fps=20, frames=True, gif=True, max_frames=400,
                   azimuth=-30.0, elevation=-12.0, distance=None),
}
_CHOICES = {
    "task.shape": SHAPES, "task.preset": ("reference", "fast"), "episode.phases": tuple(PHASES),
    "learn.space": tuple(SEARCH_SPACES), "evaluate.physics": PHYSICS,
}
# (lowest allowed, highest allowed) of numeric keys; None = unbounded on that side.
_RANGES = {
    "run.seed": (0, 2**31 - 1), "episode.control_decimation": (1, 1000), "evaluate.chunk_size": (1, 10_000_000),
    "evaluate.cpu_max_batch": (0, 1_000_000), "safe.gradient_start": (0, 100_000), "safe.gradient_lr": (1e-6, 10.0),
    "evaluate.max_batch": (1, 1_000_000_000), "render.width": (16, 4096),
    "render.height": (16, 4096), "render.fps": (1, 240), "render.max_frames": (1, 100_000),
    "render.elevation": (-90.0, 90.0), "render.distance": (0.1, 100.0),
    "task.radius_m": (1e-3, 10.0), "task.speed_mps": (1e-3, 10.0), "task.depth_m": (0.0, 0.5),
    "task.center_y_m": (-100.0, 100.0), "task.center_z_m": (-100.0, 100.0),
    "episode.trace_s": (1e-3, 3600.0), "episode.settle_s": (0.0, 3600.0),
    "episode.ramp_s": (0.0, 3600.0), "episode.hold_s": (0.0, 3600.0),
    "episode.max_no_contact_s": (0.0, 3600.0), "episode.max_saturation_s": (0.0, 3600.0),
}


def _kind(field: str) -> str:
    """The type of a key as `bo.check_type` reads it (see DEFAULTS)."""
    sec, key = field.split(".")
    default = DEFAULTS[sec][key]
    if default is not None:
        return type(default).__name__
    return "float" if field in _RANGES else "str" if field in _CHOICES else "tuple"


def _checked(field: str, v, kind: str, choices=None, lo=None, hi=None):
    """v as a value of type `kind`, one of `choices` and inside [lo, hi] where given, checked by
    BOConfig's field check (`bo.check_type`: numbers finite, integers whole), or ConfigError."""
    try:
        return bo.check_type(field, v, kind, choices, lo, hi)
    except FieldError as e:
        raise ConfigError(f"{e.field}: {e.reason}") from None


def _check_value(field: str, v):
    if field in _CHECKS:  # the keys that are not of one type
        return _CHECKS[field](v)
    if v is None:
        return None
    v = _checked(field, v, _kind(field), _CHOICES.get(field), *_RANGES.get(field, (None, None)))
    return list(v) if isinstance(v, tuple) else v


def _check_surface(v):
    if isinstance(v, str):
        if v not in FRICTION_PRESETS:
            raise ConfigError(f"task.surface: unknown surface {v!r}; allowed: "
                              f"{sorted(FRICTION_PRESETS)} or a friction coefficient mu >= 0")
        return v
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"task.surface: expected a surface name or a number, got {v!r}")
    if not math.isfinite(v) or v < 0 or v > 10:
        raise ConfigError(f"task.surface: friction coefficient mu must be in [0, 10], got {v!r}")
    return float(v)


def _check_gains_base(v):
    if isinstance(v, str):
        if v not in ("default", "expert"):
            raise ConfigError(f"gains.base: unknown {v!r}; allowed: 'default', 'expert' or 12 numbers")
        return v
    return _check_gain_list("gains.base", v)


def _check_gain_list(field, v):
    if not isinstance(v, (list, tuple)) or len(v) != NUM_GAINS:
        raise ConfigError(f"{field}: expected a list of {NUM_GAINS} gains, got {v!r}")
    return list(_checked(field, v, "tuple", None, *GAIN_BOUNDS))


_CHECKS = {"task.surface": _check_surface, "gains.base": _check_gains_base,
           "gains.values": lambda v: None if v is None else _check_gain_list("gains.values", v)}


def validate(cfg: dict) -> dict:
    """Check every section and key of a config dict; returns a normalised copy (defaults filled).

    Raises ConfigError naming the first bad field."""
    if not isinstance(cfg, dict):
        raise ConfigError(f"config: expected a table of sections, got {type(cfg).__name__}")
    out = copy.deepcopy(DEFAULTS)
    for sec, table in cfg.items():
        if sec not in DEFAULTS:
            raise ConfigError(f"config: unknown section [{sec}]; allowed: {list(DEFAULTS)}")
        if not isinstance(table, dict):
            raise ConfigError(f"{sec}: expected a table [{sec}], got {table!r}")
        for key, v in table.items():
            field = f"{sec}.{key}"
            if key not in DEFAULTS[sec]:
                raise ConfigError(f"{field}: unknown key; allowed in [{sec}]: {sorted(DEFAULTS[sec])}")
            if (sec == "learn" and key in BO_KEYS) or (sec == "safe" and key in SAFE_KEYS):
                out[sec][key] = v  # checked below, by BOConfig / SafeSearchConfig
            else:
                out[sec][key] = _check_value(field, v)
    for sec, keys, check in (("learn", BO_KEYS, functools.partial(bo.check_settings, exclude=BO_NOT_IN_CONFIG)),
                             ("safe", SAFE_KEYS, safe_search.check_settings)):
        try:
            checked = check({k: out[sec][k] for k in keys})
        except FieldError as e:
            raise ConfigError(f"{sec}.{e.field}: {e.reason}") from None
        out[sec].update(_lists(checked))  # normalised values (numbers as floats, lists for tuples)
    b = out["learn"]["bounds"]
    lo, hi = GAIN_BOUNDS
    if b is not None and (len(b) != 2 or not lo <= b[0] < b[1] <= hi):
        raise ConfigError(f"learn.bounds: expected [lower, upper] with {lo} <= lower < upper <= {hi} "
                          f"(inside the gain range), got {b!r}")
    k = out["safe"]["gradient_start"]
    if k > out["learn"]["n_init"]:
        raise ConfigError(f"safe.gradient_start: must be in [0, learn.n_init = {out['learn']['n_init']}], got {k}")
    if k > 0 and not out["safe"]["enabled"]:
        raise ConfigError("safe.gradient_start: it starts the safe learner's design; it needs safe.enabled = true")
    if k > 0 and not out["learn"]["first_point_default"]:
        raise ConfigError("safe.gradient_start: the path starts at the default gains; it needs "
                          "learn.first_point_default = true")
    if out["evaluate"]["chunk_size"] > out["evaluate"]["max_batch"]:
        raise ConfigError("evaluate.chunk_size: must be <= evaluate.max_batch")
    return out


def load(path: str | None = None, overrides: list[str] | dict | None = None) -> dict:
    """Read TOML `path` (None: defaults), apply overrides, validate.

    overrides: ["section.key=VALUE", ...] (VALUE in TOML syntax; bare words are taken as strings)
    or a dict {"section.key": value}."""
    data: dict = {}
    if path is not None:
        try:
            with open(path, "rb") as f:
                data = tomllib.load(f)
        except OSError as e:
            raise ConfigError(f"config: cannot read {path}: {e.strerror}") from None
        except UnicodeDecodeError:
            raise ConfigError(f"config {path}: malformed TOML: not UTF-8 text") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"config {path}: malformed TOML: {e}") from None
    apply_overrides(data, overrides or {})
    return validate(data)


def parse_override(item: str, flat: bool = False) -> tuple[str, Any]:
    """'learn.budget=8' -> ('learn.budget', 8); a value that is not TOML is taken as a string.
    flat=True: the studies' flat keys ('budget=8'), whose values must be TOML."""
    key, sep, raw = item.partition("=")
    key, raw = key.strip(), raw.strip()
    if not sep or not key or (not flat and "." not in key):
        raise ConfigError(f"--set: expected {'KEY' if flat else 'SECTION.KEY'}=VALUE, got {item!r}")
    try:
        return key, tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError as e:
        if flat:
            raise ConfigError(f"--set {key}: malformed TOML value {raw!r} ({e})") from None
        return key, raw


def apply_overrides(data: dict, overrides) -> dict:
    items = overrides.items() if isinstance(overrides, dict) else map(parse_override, overrides)
    for key, value in items:
        sec, _, name = key.partition(".")
        if sec not in DEFAULTS:
            raise ConfigError(f"{key}: unknown section [{sec}]; allowed: {list(DEFAULTS)}")
        table = data.setdefault(sec, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{sec}: expected a table [{sec}], got {table!r}")
        table[name] = value
    return data


def to_toml(cfg: dict) -> str:
    """The resolved config as TOML (keys that are not set are written as comments)."""
    lines = ["# Resolved mjx-hexa config (defaults filled in); re-run with --config this file."]
    for sec, table in cfg.items():
        lines.append(f"\n[{sec}]")
        for k, v in table.items():
            # JSON's booleans, finite numbers, strings and arrays are written as TOML writes them
            # (non-ASCII text as itself: JSON's surrogate-pair escapes are not valid TOML)
            lines.append(f"# {k} = (not set)" if v is None else
                         f"{k} = {json.dumps(v, allow_nan=False, ensure_ascii=False)}".replace("\x7f", "\\u007f"))
    return "\n".join(lines) + "\n"


def diff(a: dict, b: dict, fields=tuple(DEFAULTS)) -> list[str]:
    """Of `fields` (whole sections, or "section.key"), those whose values differ between two resolved
    configs (a key one of them lacks, e.g. from an older version of the tool, counts as its default)."""
    out = []
    for field in fields:
        sec, _, key = field.partition(".")
        for k in [key] if key else DEFAULTS[sec]:
            va, vb = (c.get(sec, {}).get(k, DEFAULTS[sec][k]) for c in (a, b))
            if va != vb:
                out.append(f"{sec}.{k}: {va!r} != {vb!r}")
    return out
