"""Configuration of the hexarotor gain-learning study, read from TOML with validation."""

from __future__ import annotations

import dataclasses
import tomllib
from typing import Any

from mjx_hexa.sim.gains import SEARCH_SPACES
from mjx_hexa.sim.model import FRICTION_PRESETS
from mjx_hexa.sim.task import SHAPES

# The thesis's four ablations: (optimizer, conditioning).
ABLATIONS = {
    "local+logistic": ("local", "logistic"),
    "local": ("local", "none"),
    "logistic": ("global", "logistic"),
    "neither": ("global", "none"),
}


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    name: str = "small"
    preset: str = "fast"  # task preset: "reference" (SPEC) or "fast" (CPU)
    shapes: tuple[str, ...] = SHAPES
    surfaces: tuple[str, ...] = tuple(FRICTION_PRESETS)
    seeds: int = 2
    seed: int = 0
    budget: int = 50
    n_init: int = 10
    acquisition: str = "pi"
    acq_param: float = 0.001
    kernel: str = "matern52"
    design: str = "lhs"
    spaces: tuple[str, ...] = ("4d",)
    ablations: tuple[str, ...] = tuple(ABLATIONS)
    box_frac: float = 0.1
    logistic_l: float = 0.5
    fit_restarts: int = 4
    fit_steps: int = 60
    num_raw_samples: int = 1024
    num_restarts: int = 8
    num_steps: int = 30
    num_samples_per_box: int = 256
    num_restarts_per_box: int = 2
    chunk_size: int | None = None  # episodes per vmapped chunk of a round's MJX batch (None: all)
    acq_chunk_size: int | None = None  # acquisition evaluations per chunk inside the optimisers
    # Beyond the thesis (each phase can be switched off).
    learn_12d: bool = True
    random_search: bool = True
    batch_q: tuple[int, ...] = (16, 256)
    batch_rounds: tuple[int, ...] = (4, 2)
    batch_surfaces: tuple[str, ...] = ("glass", "silver")
    robust: bool = True
    unseen_friction: float = 1.0
    gradient: bool = True
    gradient_steps: int = 12
    gradient_pairs: int = 2
    gradient_sigma: float = 0.1
    gradient_lr: float = 0.08
    out_dir: str = "results/hexarotor"

    def __post_init__(self):
        def bad(field, allowed, value):
            raise ValueError(f"{field}: allowed {allowed}, got {value!r}")

        if self.preset not in ("reference", "fast"):
            bad("preset", "'reference' or 'fast'", self.preset)
        for s in self.shapes:
            if s not in SHAPES:
                bad("shapes", list(SHAPES), s)
        for s in tuple(self.surfaces) + tuple(self.batch_surfaces):
            if s not in FRICTION_PRESETS:
                bad("surfaces", sorted(FRICTION_PRESETS), s)
        for s in self.spaces:
            if s not in SEARCH_SPACES:
                bad("spaces", sorted(SEARCH_SPACES), s)
        for a in self.ablations:
            if a not in ABLATIONS:
                bad("ablations", sorted(ABLATIONS), a)
        if self.seeds < 1:
            bad("seeds", ">= 1", self.seeds)
        if not 1 <= self.n_init < self.budget:
            bad("n_init", f"[1, budget - 1 = {self.budget - 1}]", self.n_init)
        if len(self.batch_q) != len(self.batch_rounds):
            bad("batch_rounds", "one entry per batch_q", self.batch_rounds)
        if any(q < 1 for q in self.batch_q) or any(r < 1 for r in self.batch_rounds):
            bad("batch_q/batch_rounds", "q >= 1 and rounds >= 1", (self.batch_q, self.batch_rounds))
        if not 0 < self.box_frac <= 1:
            bad("box_frac", "(0, 1]", self.box_frac)
        if self.unseen_friction < 0:
            bad("unseen_friction", ">= 0", self.unseen_friction)


def load_config(path: str | None, overrides: dict[str, Any] | None = None) -> StudyConfig:
    """Read a TOML file (flat keys = StudyConfig fields), apply overrides, validate."""
    data: dict[str, Any] = {}
    if path:
        with open(path, "rb") as f:
            try:
                data = tomllib.load(f)
            except tomllib.TOMLDecodeError as e:
                raise ValueError(f"config {path}: malformed TOML: {e}") from None
    data.update(overrides or {})
    fields = {f.name: f for f in dataclasses.fields(StudyConfig)}
    for k in data:
        if k not in fields:
            raise ValueError(f"config: unknown field {k!r}; allowed: {sorted(fields)}")
    for k, v in list(data.items()):
        if isinstance(v, list):
            data[k] = tuple(v)
        default = fields[k].default
        expected = type(default) if default is not None else None
        if expected in (int, float) and not (isinstance(v, (int, float)) and not isinstance(v, bool)):
            raise ValueError(f"config.{k}: expected a number, got {v!r}")
        if expected is int and isinstance(v, float):
            raise ValueError(f"config.{k}: expected an integer, got {v!r}")
        if expected is str and not isinstance(v, str):
            raise ValueError(f"config.{k}: expected a string, got {v!r}")
        if expected is bool and not isinstance(v, bool):
            raise ValueError(f"config.{k}: expected true or false, got {v!r}")
        if expected is tuple and not isinstance(data[k], tuple):
            raise ValueError(f"config.{k}: expected a list, got {v!r}")
    return StudyConfig(**data)
