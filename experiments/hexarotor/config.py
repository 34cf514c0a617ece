"""Configuration of the hexarotor gain-learning study, read from TOML with validation.

A TOML file holds flat keys: the study's own fields (StudyConfig) and BO settings, which are
`gp_jax.BOConfig` fields (its defaults, its validation) except those the study sets per method
(`experiments.study_config` reads and checks both).
"""

from __future__ import annotations

import dataclasses
import warnings

from experiments import study_config
from experiments.study_config import fail
from gp_jax import bo, safe_search
from gp_jax.bo import setting
from gp_jax.validation import FieldError
from mjx_hexa.sim.gains import SEARCH_SPACES
from mjx_hexa.sim.model import FRICTION_PRESETS
from mjx_hexa.sim.rollout import PHYSICS
from mjx_hexa.sim.task import SHAPES

# The thesis's four ablations: (optimizer, conditioning).
ABLATIONS = {
    "local+logistic": ("local", "logistic"),
    "local": ("local", "none"),
    "logistic": ("global", "logistic"),
    "neither": ("global", "none"),
}
SURFACES, SPACES = tuple(FRICTION_PRESETS), tuple(SEARCH_SPACES)
# The gradient phase's methods: smoothed (antithetic) and exact (forward mode) ascent from the
# default gains, and the hybrid (BO's best polished by smoothed steps).
GRADIENT_METHODS = ("smoothed", "exact", "hybrid")


@dataclasses.dataclass(frozen=True)
class StudyConfig(study_config.StudyConfig):
    # BOConfig fields the study sets itself: per method (space, ablation, batch phase) or from the reward.
    BO_SET_BY_STUDY = ("dims", "failure_value", "optimizer", "conditioning", "q", "batch_method")

    name: str = "small"
    # task preset: "reference" (SPEC) or "fast" (CPU)
    preset: str = setting("fast", choices=("reference", "fast"))
    shapes: tuple[str, ...] = setting(SHAPES, choices=SHAPES)
    surfaces: tuple[str, ...] = setting(SURFACES, choices=SURFACES)
    seeds: int = setting(2, lo=1)
    seed: int = 0
    spaces: tuple[str, ...] = setting(("4d",), choices=SPACES)
    ablations: tuple[str, ...] = setting(tuple(ABLATIONS), choices=tuple(ABLATIONS))
    # episodes per vmapped chunk of a round's MJX batch (None: all)
    episode_chunk_size: int | None = setting(None, lo=1)
    # the physics step of every episode (RolloutOptions.physics): "mjx" (mjx.step, the committed
    # results') or "fused" (mjx_hexa/sim/fused.py: the same physics for this scene, no solver loop)
    physics: str = setting("mjx", choices=PHYSICS)
    # XLA's GPU fusion autotuner (mjx_hexa.app.compile_cache.GPU_FLAG turns it off when false).
    # The committed GPU results ran with it on. On one H100 the q = 256 batch variant's later-rounds
    # program had not compiled about 330 s after round 0 with it on (XLA's slow-compile alarm); the
    # random-function study's d = 12 cells compile in seconds with it off. No effect on a CPU.
    gpu_fusion_autotuner: bool = True
    # Beyond the thesis (each phase can be switched off).
    learn_12d: bool = True
    random_search: bool = True
    batch_q: tuple[int, ...] = setting((16, 256), lo=1)
    batch_rounds: tuple[int, ...] = setting((4, 2), lo=1)
    batch_surfaces: tuple[str, ...] = setting(("glass", "silver"), choices=SURFACES)
    robust: bool = True
    unseen_friction: float = setting(1.0, lo=0)
    gradient: bool = True
    gradient_steps: int = setting(12, lo=1)
    gradient_pairs: int = setting(2, lo=1)
    gradient_sigma: float = setting(0.1, above=0)
    gradient_lr: float = setting(0.08, above=0)
    # runs per cell of the gradient phase (seeds 0..k-1 of the protocol's: the same keys, and the
    # hybrid polishes each seed's own BO result); the exact method is deterministic, so it is flown
    # once per cell and its path shared by the cell's seeds
    gradient_seeds: int = setting(1, lo=1)
    # which of the gradient phase's methods run (the hybrid needs a protocol or a q = 1 batch result)
    gradient_methods: tuple[str, ...] = setting(GRADIENT_METHODS, choices=GRADIENT_METHODS)
    # The safe learner in the protocol (driver Method kind "safe", gp_jax.safe_search, log
    # coordinates): one method per space named here, e.g. ["4d", "12d_stable"]; none by default.
    safe_spaces: tuple[str, ...] = setting((), choices=SPACES)
    # The safe learner in the batch phase too: one method per space named here, proposing q
    # episodes a round in lock-step with 4-D batch BO at the same q and rounds (equal rounds, q
    # free), e.g. ["12d_stable"]; none by default.
    batch_safe_spaces: tuple[str, ...] = setting((), choices=SPACES)
    safe_delta: float = 0.05
    safe_box_frac: float = 0.2
    # where the safe search's samples lie in each box: "uniform" or "shells" (edge to 1/16 of the
    # box; SafeSearchConfig.box_sampling, for many dimensions or large boxes)
    safe_box_sampling: str = setting("uniform", choices=safe_search.BOX_SAMPLING)
    # candidates from each box's centre toward its most promising sample, 1/2 .. 2^-L of the way
    # (SafeSearchConfig.line_steps; 0: none), so that a search with no feasible sample steps
    # instead of repeating the centre
    safe_line_steps: int = setting(0, lo=0, hi=30)
    # what the margin GP is told of a failed episode is at least this (SafeSearchConfig.
    # failed_margin_floor; -1: the margins as observed)
    safe_failed_margin_floor: float = setting(-1.0, lo=-1.0, hi=-0.001)
    # the safe methods' margin of a safe episode is at most its mean normal force over the first
    # second of the slide / this force (N), clipped to [0, 1] (GainObjective.onset_margin_n; 0: off)
    safe_onset_margin_n: float = setting(0.0, lo=0.0, hi=100.0)
    # the gradient start: the first k episodes of each safe method's initial design are an exact
    # gradient ascent path from the default gains (mjx_hexa.learning.ascent, forward mode, float64,
    # Adam at gradient_lr in log space, one episode a step), the rest its own design (0: off; k <= n_init)
    safe_gradient_start: int = setting(0, lo=0)
    # the margin GP's lengthscale (SafeSearchConfig.safety_lengthscale, unit cube of the log gains)
    safe_lengthscale: float = setting(0.2, above=0, hi=10)
    # per-space overrides of safe_lengthscale, e.g. {"4d" = 0.05} (the fast task's CPU evidence,
    # docs/study_hexarotor.md: the 4-D box wants 0.05, 12d_stable the default 0.2), or one per
    # gain of the space, e.g. {"4d" = [0.05, 0.05, 0.05, 0.2]} (Kt_xx, Kt_yy, Kv_x, Kv_y)
    safe_lengthscale_by_space: dict = dataclasses.field(default_factory=dict)
    # per-space overrides of safe_delta, e.g. {"4d" = 0.05} (the reference task's CPU evidence,
    # docs/study_hexarotor.md "The 4-D safe learner's stall": 4-D gains E_t at 0.05 without
    # failures, 12d_stable fails about once a run there and keeps 0.01)
    safe_delta_by_space: dict = dataclasses.field(default_factory=dict)
    # the margin GP's hyperparameters (SafeSearchConfig.safety_hyperparameters): "fixed" (the
    # lengthscale above in every dimension) or "fit" (ML-II every round, one lengthscale per
    # dimension inside safe_lengthscale_bounds, starting from the lengthscale above). The upper
    # bound caps how far a few safe points vouch: the fit without a cap (1.0) is over-confident.
    safe_hyperparameters: str = setting("fixed", choices=safe_search.SAFETY_HYPERPARAMETERS)
    safe_lengthscale_bounds: tuple[float, ...] = setting(safe_search.SafeSearchConfig.safety_lengthscale_bounds,
                                                         above=0, hi=10)
    # with "fit": fit only while fewer than this many episodes are observed, the fixed lengthscale
    # after (0: fit every round)
    safe_fit_until: int = setting(0, lo=0)
    # q > 1: "per_pick" (each pick P(safe) >= 1 - delta) or "split" (delta / q per pick, so that
    # P(any pick of a round fails) <= delta): SafeSearchConfig.batch_delta
    safe_batch_delta: str = setting("per_pick", choices=safe_search.BATCH_DELTA)
    # CMA-ES baseline (phase "cmaes", pycma): one variant per (popsize, rounds) pair, in each space.
    cmaes_spaces: tuple[str, ...] = setting(("4d", "12d"), choices=SPACES)
    cmaes_popsize: tuple[int, ...] = setting((10, 16), lo=2)
    cmaes_rounds: tuple[int, ...] = setting((5, 41), lo=1)
    cmaes_sigma0: float = setting(0.25, above=0, hi=1)  # a fraction of each bound's width
    out_dir: str = "results/hexarotor"

    def check(self):
        if not self.n_init < self.budget:
            fail("n_init", f"must be in [1, budget - 1 = {self.budget - 1}], got {self.n_init}")
        if not self.gradient_methods:
            fail("gradient_methods", f"must name at least one of {list(GRADIENT_METHODS)} (switch the phase off "
                 "with gradient = false or leave it out of --phases)")
        if self.gradient_seeds > self.seeds:
            fail("gradient_seeds", f"must be in [1, seeds = {self.seeds}] (the hybrid starts from those seeds' BO "
                 f"results), got {self.gradient_seeds}")
        if self.safe_gradient_start > self.n_init:
            fail("safe_gradient_start", f"must be in [0, n_init = {self.n_init}], got {self.safe_gradient_start}")
        if self.safe_gradient_start > 0 and not (self.safe_spaces or self.batch_safe_spaces):
            warnings.warn("safe_gradient_start: set, but no safe method runs (safe_spaces and batch_safe_spaces "
                          "are empty); it changes nothing", stacklevel=2)
        if len(self.batch_q) != len(self.batch_rounds):
            fail("batch_rounds", f"must have one entry per batch_q, got {self.batch_rounds}")
        if len(self.cmaes_popsize) != len(self.cmaes_rounds):
            fail("cmaes_rounds", f"must have one entry per cmaes_popsize, got {self.cmaes_rounds}")
        limits = self.__dataclass_fields__["safe_lengthscale"].metadata  # the same range as safe_lengthscale

        def lengthscale(name, space, value):
            v = bo.check_type(name, value, "float | tuple[float, ...]", **limits)
            dims = SEARCH_SPACES[space].dim
            if isinstance(v, tuple) and len(v) != dims:
                gains = ", ".join(SEARCH_SPACES[space].names)
                fail(name, f"must be one lengthscale or {dims}, one per gain ({gains}), got {list(value)}")
            return v

        def delta(name, space, value):
            v = bo.check_type(name, value, "float", above=0)
            if v >= 0.5:
                fail(name, f"must be in (0, 1/2), got {value!r}")
            return v

        self._check_by_space("safe_lengthscale_by_space", "lengthscale (or a list of one per gain)", lengthscale)
        self._check_by_space("safe_delta_by_space", "delta", delta)
        lo_hi = self.safe_lengthscale_bounds
        if len(lo_hi) != 2 or lo_hi[0] > lo_hi[1]:
            fail("safe_lengthscale_bounds", f"must be [lower, upper] with 0 < lower <= upper <= 10, got {list(lo_hi)}")
        try:
            self.safe_config()
        except ValueError as e:
            fail("safe_delta/safe_box_frac/safe_lengthscale", str(e))

    def _check_by_space(self, field: str, what: str, check_value):
        """`field`, a table of search space -> value, each value checked by check_value(name, space,
        value) (a FieldError names the entry); a warning for spaces no safe method uses."""
        table = getattr(self, field)
        if not isinstance(table, dict):
            fail(field, f'must be a table of search space -> {what}, e.g. {{"4d" = 0.05}}, got {table!r}')
        checked = {}
        for space, value in table.items():
            if space not in SPACES:
                fail(f"{field}.{space}", f"unknown search space; allowed: {list(SPACES)}")
            try:
                checked[space] = check_value(f"{field}.{space}", space, value)
            except FieldError as e:
                fail(e.field, e.reason)
        object.__setattr__(self, field, checked)
        unused = sorted(set(checked) - set(self.safe_spaces) - set(self.batch_safe_spaces))
        if unused:
            warnings.warn(f"{field}: no safe method uses {unused} (safe_spaces {list(self.safe_spaces)}, "
                          f"batch_safe_spaces {list(self.batch_safe_spaces)}); those entries have no effect",
                          UserWarning, stacklevel=3)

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

    def safe_config(self, space: str | None = None) -> safe_search.SafeSearchConfig:
        """The safe methods' settings: SafeSearchConfig with the study's delta of `space`
        (safe_delta_by_space, else safe_delta) and box, log coordinates,
        the margin GP's lengthscale of `space` (safe_lengthscale_by_space, else safe_lengthscale;
        with safe_hyperparameters "fit" the fit's start) and its fit settings."""
        lengthscale = self.safe_lengthscale_by_space.get(space, self.safe_lengthscale)
        delta = self.safe_delta_by_space.get(space, self.safe_delta)
        return safe_search.SafeSearchConfig(delta=delta, box_frac=self.safe_box_frac,
                                            safety_lengthscale=lengthscale,
                                            safety_hyperparameters=self.safe_hyperparameters,
                                            safety_lengthscale_bounds=tuple(self.safe_lengthscale_bounds),
                                            safety_fit_until=self.safe_fit_until,
                                            batch_delta=self.safe_batch_delta, box_sampling=self.safe_box_sampling,
                                            line_steps=self.safe_line_steps,
                                            failed_margin_floor=self.safe_failed_margin_floor, coordinates="log")


load_config = StudyConfig.load
