"""Study configuration: a frozen dataclass loaded from TOML, validated, expanded into cells.

A cell is one set of static settings (acquisition name, optimiser, design, n_init, dims);
all its acquisition parameters and functions run as one vmapped computation. The TOML's flat keys
are the study's own fields and BO settings (`gp_jax.BOConfig` fields, its defaults and validation)
but those the grid sweeps (BO_SET_BY_STUDY).
"""

from __future__ import annotations

import dataclasses

from experiments import study_config
from experiments.study_config import fail
from gp_jax import bo
from gp_jax.bo import setting

from .functions import SUPPORTED_DIMS, HillsFamily

ACQUISITIONS = ("pi", "ei", "ucb")
OPTIMIZERS = ("global", "local")
DESIGNS = ("uniform", "lhs")


@dataclasses.dataclass(frozen=True)
class Cell:
    """Static settings of one compiled, vmapped computation.

    variants: ((param, design), ...) run side by side as data: the acquisition parameter
    (xi or kappa) and the initial design (the points are made outside run_bo and passed in).
    """

    acquisition: str
    optimizer: str
    n_init: int
    dims: int
    variants: tuple

    @property
    def name(self) -> str:
        return f"{self.acquisition}_{self.optimizer}_init{self.n_init}_d{self.dims}"

    @property
    def params(self) -> tuple:
        return tuple(p for p, _ in self.variants)

    @property
    def designs(self) -> tuple:
        return tuple(d for _, d in self.variants)


@dataclasses.dataclass(frozen=True)
class StudyConfig(study_config.StudyConfig):
    """Everything a study run needs. Field meanings are in the TOML files' comments."""

    # BOConfig fields the grid sets per cell (or that hills functions never need: failure_value).
    BO_SET_BY_STUDY = ("dims", "failure_value", "acquisition", "acq_param", "optimizer", "n_init", "design")

    name: str
    seed: int = 0
    dims: tuple[int, ...] = setting((1, 2, 3, 4, 5), choices=SUPPORTED_DIMS)
    num_functions: int = setting(100, lo=2)  # >= 2: intervals need a spread
    # acquisition sweep: every acquisition x every optimiser, random init with sweep_n_init
    acquisitions: tuple[str, ...] = setting(ACQUISITIONS, choices=ACQUISITIONS)
    pi_params: tuple[float, ...] = setting((1e-4, 1e-3, 1e-2, 1e-1, 1.0), lo=0)
    ei_params: tuple[float, ...] = setting((1e-4, 1e-3, 1e-2, 1e-1, 1.0), lo=0)
    ucb_params: tuple[float, ...] = setting((0.1, 0.5, 1.0, 2.0, 5.0), lo=0)
    optimizers: tuple[str, ...] = setting(OPTIMIZERS, choices=OPTIMIZERS)
    sweep_design: str = setting("uniform", choices=DESIGNS)
    sweep_n_init: int = setting(10, lo=1)
    # initial-design comparison, one acquisition setting
    init_designs: tuple[str, ...] = setting(DESIGNS, choices=DESIGNS)
    init_n_inits: tuple[int, ...] = setting((10, 25), lo=1)
    init_acquisition: str = setting("pi", choices=ACQUISITIONS)
    init_param: float = setting(1e-3, lo=0)
    init_optimizer: str = setting("global", choices=OPTIMIZERS)
    # compute layout: at most max_runs_per_call runs per compiled call
    max_runs_per_call: int = setting(4096, lo=1)
    # stop starting new cells once the grid's wall time would pass this (None: no limit)
    max_minutes: float | None = setting(None, above=0)
    # function family (a [family] table in the TOML file)
    family: HillsFamily = HillsFamily()
    # BO settings (`bo`, from the base): budget, the surrogate fit and the acquisition optimisers,
    # chunk_size (acquisition evaluations held at once per run); any BOConfig field but BO_SET_BY_STUDY.

    def check(self):
        if not self.name or not all(c.isalnum() or c in "-_" for c in self.name):
            fail("name", f"must be non-empty letters, digits, '-' or '_', got {self.name!r}")
        if len(self.dims) == 0:
            fail("dims", "must list at least one dimension")
        if self.budget < 2:
            fail("budget", f"must be >= 2, got {self.budget}")
        for a in self.acquisitions:
            if len(getattr(self, f"{a}_params")) == 0:
                fail(f"{a}_params", "must list at least one value")
        for n in (*self.init_n_inits, self.sweep_n_init):
            if not n < self.budget:
                fail("init_n_inits", f"initial points must be in [1, budget), got {n}")

    def bo_config(self, cell: Cell) -> bo.BOConfig:
        """gp_jax static config of a cell. acq_param and the initial points (so the design) are
        passed to run_bo per run as data; BOConfig.design is then unused."""
        return bo.BOConfig(dims=cell.dims, n_init=cell.n_init, acquisition=cell.acquisition,
                           acq_param=cell.params[0], optimizer=cell.optimizer, design="uniform",
                           **self.bo)

    # ------------------------------------------------------------------ cells
    def cells(self) -> list[Cell]:
        """Cells grouped by dimension in the order of `dims` (a time-limited run finishes
        whole dimensions first).

        Sweep: every acquisition x optimiser with sweep_design / sweep_n_init, all parameter
        values as variants. Init study (init_acquisition, init_param, init_optimizer): every
        design x n_init; variants with the sweep's static settings join that sweep cell.
        """
        # (acquisition, optimizer, n_init) -> variants; the same for every dimension
        cells = {(a, o, self.sweep_n_init): [(p, self.sweep_design) for p in getattr(self, f"{a}_params")]
                 for a in self.acquisitions for o in self.optimizers}
        for n in self.init_n_inits:
            variants = cells.setdefault((self.init_acquisition, self.init_optimizer, n), [])
            for dsg in self.init_designs:
                if (self.init_param, dsg) not in variants:
                    variants.append((self.init_param, dsg))
        return [Cell(a, o, n, d, tuple(v)) for d in self.dims for (a, o, n), v in cells.items()]


def load(path, **overrides) -> StudyConfig:
    """Read a TOML file; keyword overrides (e.g. dims=(8, 12)) replace its fields (None: left as is)."""
    return StudyConfig.load(path, overrides)
