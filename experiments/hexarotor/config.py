"""Configuration of the hexarotor gain-learning study, read from TOML with validation.

A TOML file holds flat keys: the study's own fields (StudyConfig) and BO settings, which are
`gp_jax.BOConfig` fields (its defaults, its validation) except those the study sets per method.
"""

from __future__ import annotations

import dataclasses
import tomllib
from typing import Any

from gp_jax import bo, safe_search
from gp_jax.validation import FieldError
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
# BOConfig fields the study sets itself: per method (space, ablation, batch phase) or from the reward.
BO_SET_BY_STUDY = ("dims", "failure_value", "optimizer", "conditioning", "q", "batch_method")


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    name: str = "small"
    preset: str = "fast"  # task preset: "reference" (SPEC) or "fast" (CPU)
    shapes: tuple[str, ...] = SHAPES
    surfaces: tuple[str, ...] = tuple(FRICTION_PRESETS)
    seeds: int = 2
    seed: int = 0
    spaces: tuple[str, ...] = ("4d",)
    ablations: tuple[str, ...] = tuple(ABLATIONS)
    episode_chunk_size: int | None = None  # episodes per vmapped chunk of a round's MJX batch (None: all)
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
    # The safe learner in the protocol (driver Method kind "safe", gp_jax.safe_search, log
    # coordinates): one method per space named here, e.g. ["4d", "12d_stable"]; none by default.
    safe_spaces: tuple[str, ...] = ()
    safe_delta: float = 0.05
    safe_box_frac: float = 0.2
    # CMA-ES baseline (phase "cmaes", pycma): one variant per (popsize, rounds) pair, in each space.
    cmaes_spaces: tuple[str, ...] = ("4d", "12d")
    cmaes_popsize: tuple[int, ...] = (10, 16)
    cmaes_rounds: tuple[int, ...] = (5, 41)
    cmaes_sigma0: float = 0.25
    out_dir: str = "results/hexarotor"
    # BO settings (BOConfig fields but BO_SET_BY_STUDY), every one filled in; see `load_config`.
    bo: dict = dataclasses.field(default_factory=lambda: bo.check_settings({}, BO_SET_BY_STUDY))

    def __post_init__(self):
        def bad(field, allowed, value):
            raise ValueError(f"{field}: allowed {allowed}, got {value!r}")

        if self.preset not in ("reference", "fast"):
            bad("preset", "'reference' or 'fast'", self.preset)
        choices = (("shapes", self.shapes, list(SHAPES)),
                   ("surfaces", (*self.surfaces, *self.batch_surfaces), sorted(FRICTION_PRESETS)),
                   ("spaces", self.spaces, sorted(SEARCH_SPACES)), ("ablations", self.ablations, sorted(ABLATIONS)),
                   ("safe_spaces", self.safe_spaces, sorted(SEARCH_SPACES)),
                   ("cmaes_spaces", self.cmaes_spaces, sorted(SEARCH_SPACES)))
        for field, values, allowed in choices:
            for v in values:
                if v not in allowed:
                    bad(field, allowed, v)
        if self.seeds < 1:
            bad("seeds", ">= 1", self.seeds)
        if not self.n_init < self.budget:
            bad("n_init", f"[1, budget - 1 = {self.budget - 1}]", self.n_init)
        if len(self.batch_q) != len(self.batch_rounds):
            bad("batch_rounds", "one entry per batch_q", self.batch_rounds)
        if any(q < 1 for q in self.batch_q) or any(r < 1 for r in self.batch_rounds):
            bad("batch_q/batch_rounds", "q >= 1 and rounds >= 1", (self.batch_q, self.batch_rounds))
        try:
            self.safe_config()
        except ValueError as e:
            raise ValueError(f"safe_delta/safe_box_frac: {e}") from None
        if len(self.cmaes_popsize) != len(self.cmaes_rounds):
            bad("cmaes_rounds", "one entry per cmaes_popsize", self.cmaes_rounds)
        if any(p < 2 for p in self.cmaes_popsize) or any(r < 1 for r in self.cmaes_rounds):
            bad("cmaes_popsize/cmaes_rounds", "popsize >= 2 and rounds >= 1",
                (self.cmaes_popsize, self.cmaes_rounds))
        if not 0.0 < self.cmaes_sigma0 <= 1.0:
            bad("cmaes_sigma0", "(0, 1] (a fraction of each bound's width)", self.cmaes_sigma0)
        if self.unseen_friction < 0:
            bad("unseen_friction", ">= 0", self.unseen_friction)

    @property
    def budget(self) -> int:
        return self.bo["budget"]

    @property
    def n_init(self) -> int:
        return self.bo["n_init"]

    def bo_config(self, dims: int, ablation: str, q: int = 1, budget: int | None = None) -> bo.BOConfig:
        """The BOConfig of one method: the study's settings, the ablation's optimizer and
        conditioning, q candidates a round (Thompson sampling for q >= 64, Kriging believer below)."""
        optimizer, conditioning = ABLATIONS[ablation]
        settings = dict(self.bo, budget=budget or self.budget)
        return bo.BOConfig(dims=dims, optimizer=optimizer, conditioning=conditioning, q=q,
                           batch_method="thompson" if q >= 64 else "kriging_believer", **settings)

    def safe_config(self) -> safe_search.SafeSearchConfig:
        """The safe methods' settings: SafeSearchConfig with the study's delta and box, log coordinates."""
        return safe_search.SafeSearchConfig(delta=self.safe_delta, box_frac=self.safe_box_frac,
                                            coordinates="log")

    def to_dict(self) -> dict:
        """Flat, as in the TOML file: the study's fields and the BO settings side by side."""
        d = dataclasses.asdict(self)
        return {**{k: v for k, v in d.items() if k != "bo"}, **self.bo}


def load_config(path: str | None, overrides: dict[str, Any] | None = None) -> StudyConfig:
    """Read a TOML file (flat keys: StudyConfig fields and BO settings), apply overrides, validate."""
    data: dict[str, Any] = {}
    if path:
        with open(path, "rb") as f:
            try:
                data = tomllib.load(f)
            except tomllib.TOMLDecodeError as e:
                raise ValueError(f"config {path}: malformed TOML: {e}") from None
    data.update(overrides or {})
    fields = {f.name: f for f in dataclasses.fields(StudyConfig) if f.name != "bo"}
    bo_keys = bo.settings(BO_SET_BY_STUDY)
    for k in data:
        if k not in fields and k not in bo_keys:
            hint = " (set per method by the study)" if k in BO_SET_BY_STUDY else ""
            raise ValueError(f"config: unknown field {k!r}{hint}; allowed: {sorted(fields)} and the "
                             f"BO settings {sorted(bo_keys)}")
    try:
        settings = bo.check_settings({k: v for k, v in data.items() if k in bo_keys}, BO_SET_BY_STUDY)
    except FieldError as e:
        raise ValueError(f"config.{e.field}: {e.reason}") from None
    study = {k: v for k, v in data.items() if k in fields}
    for k, v in list(study.items()):
        if isinstance(v, list):
            study[k] = tuple(v)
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
        if expected is tuple and not isinstance(study[k], tuple):
            raise ValueError(f"config.{k}: expected a list, got {v!r}")
    return StudyConfig(bo=settings, **study)
