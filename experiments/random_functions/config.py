"""Study configuration: a frozen dataclass loaded from TOML, validated, expanded into cells.

A cell is one set of static settings (acquisition name, optimiser, design, n_init, dims);
all its acquisition parameters and functions run as one vmapped computation. The TOML's flat keys
are the study's own fields and BO settings (`gp_jax.BOConfig` fields, its defaults and validation)
but those the grid sweeps (BO_SET_BY_STUDY).
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

from gp_jax import bo
from gp_jax.validation import FieldError

from .functions import SUPPORTED_DIMS, HillsFamily

# BOConfig fields the grid sets per cell (or that hills functions never need: failure_value).
BO_SET_BY_STUDY = ("dims", "failure_value", "acquisition", "acq_param", "optimizer", "n_init", "design")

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
class StudyConfig:
    """Everything a study run needs. Field meanings are in the TOML files' comments."""

    name: str
    seed: int = 0
    dims: tuple = (1, 2, 3, 4, 5)
    num_functions: int = 100
    # acquisition sweep: every acquisition x every optimiser, random init with sweep_n_init
    acquisitions: tuple = ACQUISITIONS
    pi_params: tuple = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)
    ei_params: tuple = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)
    ucb_params: tuple = (0.1, 0.5, 1.0, 2.0, 5.0)
    optimizers: tuple = OPTIMIZERS
    sweep_design: str = "uniform"
    sweep_n_init: int = 10
    # initial-design comparison, one acquisition setting
    init_designs: tuple = DESIGNS
    init_n_inits: tuple = (10, 25)
    init_acquisition: str = "pi"
    init_param: float = 1e-3
    init_optimizer: str = "global"
    # compute layout: at most max_runs_per_call runs per compiled call
    max_runs_per_call: int = 4096
    # stop starting new cells once the grid's wall time would pass this (None: no limit)
    max_minutes: float | None = None
    # function family
    family: HillsFamily = HillsFamily()
    # BO settings: budget, the surrogate fit and the acquisition optimisers, chunk_size (acquisition
    # evaluations held at once per run); any BOConfig field but BO_SET_BY_STUDY. Unset: BOConfig's.
    bo: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        def fail(field, msg):
            raise ValueError(f"config field '{field}': {msg}")

        try:
            object.__setattr__(self, "bo", bo.check_settings(self.bo, BO_SET_BY_STUDY))
        except FieldError as e:
            fail(e.field, e.reason)
        if not self.name or not all(c.isalnum() or c in "-_" for c in self.name):
            fail("name", f"must be non-empty letters, digits, '-' or '_', got {self.name!r}")
        for d in self.dims:
            if d not in SUPPORTED_DIMS:
                fail("dims", f"{d} not in supported {SUPPORTED_DIMS}")
        if len(self.dims) == 0:
            fail("dims", "must list at least one dimension")
        if self.num_functions < 2:
            fail("num_functions", f"must be >= 2 (intervals need a spread), got {self.num_functions}")
        if self.budget < 2:
            fail("budget", f"must be >= 2, got {self.budget}")
        choices = (("acquisitions", self.acquisitions, ACQUISITIONS),
                   ("optimizers", (*self.optimizers, self.init_optimizer), OPTIMIZERS),
                   ("init_designs", (*self.init_designs, self.sweep_design), DESIGNS),
                   ("init_acquisition", (self.init_acquisition,), ACQUISITIONS))
        for field, values, allowed in choices:
            for v in values:
                if v not in allowed:
                    fail(field, f"{v!r} not in {allowed}")
        for a in ACQUISITIONS:
            ps = getattr(self, f"{a}_params")
            if a in self.acquisitions and len(ps) == 0:
                fail(f"{a}_params", "must list at least one value")
            if any(p < 0 for p in ps):
                fail(f"{a}_params", f"values must be >= 0, got {ps}")
        for n in (*self.init_n_inits, self.sweep_n_init):
            if not 1 <= n < self.budget:
                fail("init_n_inits", f"initial points must be in [1, budget), got {n}")
        if self.max_runs_per_call < 1:
            fail("max_runs_per_call", f"must be >= 1, got {self.max_runs_per_call}")
        if self.max_minutes is not None and not self.max_minutes > 0:
            fail("max_minutes", f"must be > 0 or absent, got {self.max_minutes}")

    @property
    def budget(self) -> int:
        return self.bo["budget"]

    def bo_config(self, cell: Cell) -> bo.BOConfig:
        """gp_jax static config of a cell. acq_param and the initial points (so the design) are
        passed to run_bo per run as data; BOConfig.design is then unused."""
        return bo.BOConfig(dims=cell.dims, n_init=cell.n_init, acquisition=cell.acquisition,
                           acq_param=cell.params[0], optimizer=cell.optimizer, design="uniform",
                           **self.bo)

    # ------------------------------------------------------------------ cells
    def acq_params(self, acquisition: str) -> tuple:
        return tuple(float(p) for p in getattr(self, f"{acquisition}_params"))

    def cells(self) -> list[Cell]:
        """Cells grouped by dimension in the order of `dims` (a time-limited run finishes
        whole dimensions first).

        Sweep: every acquisition x optimiser with sweep_design / sweep_n_init, all parameter
        values as variants. Init study (init_acquisition, init_param, init_optimizer): every
        design x n_init; variants with the sweep's static settings join that sweep cell.
        """
        out = []
        for d in self.dims:
            cells: dict[tuple, list] = {}
            for a in self.acquisitions:
                for o in self.optimizers:
                    cells[(a, o, self.sweep_n_init)] = [(p, self.sweep_design) for p in self.acq_params(a)]
            for n in self.init_n_inits:
                for dsg in self.init_designs:
                    key = (self.init_acquisition, self.init_optimizer, n)
                    v = (float(self.init_param), dsg)
                    if v not in cells.setdefault(key, []):
                        cells[key].append(v)
            out += [Cell(a, o, n, d, tuple(v)) for (a, o, n), v in cells.items()]
        return out

    def to_dict(self) -> dict:
        """Flat, as in the TOML file: the study's fields and the BO settings side by side."""
        d = dataclasses.asdict(self)
        settings = {k: list(v) if isinstance(v, tuple) else v for k, v in d.pop("bo").items()}
        return {**d, **settings}


def from_dict(raw: dict) -> StudyConfig:
    """Build a StudyConfig from a plain dict (TOML tables flattened as documented)."""
    raw = dict(raw)
    known = {f.name for f in dataclasses.fields(StudyConfig)} - {"bo"}
    bo_keys = bo.settings(BO_SET_BY_STUDY)
    fam = raw.pop("family", {})
    unknown = sorted(set(raw) - known - set(bo_keys))
    if unknown:
        raise ValueError(f"config field '{unknown[0]}': unknown field (known: {sorted(known)} and "
                         f"the BO settings {sorted(bo_keys)})")
    settings = {k: raw.pop(k) for k in list(raw) if k in bo_keys}
    fam_known = {f.name for f in dataclasses.fields(HillsFamily)}
    bad = sorted(set(fam) - fam_known)
    if bad:
        raise ValueError(f"config field 'family.{bad[0]}': unknown field (known: {sorted(fam_known)})")
    if "name" not in raw:
        raise ValueError("config field 'name': required")
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()}
    for k in ("seed", "num_functions", "sweep_n_init", "max_runs_per_call"):
        if k in kw and (not isinstance(kw[k], int) or isinstance(kw[k], bool)):
            raise ValueError(f"config field '{k}': must be an integer, got {kw[k]!r}")
    return StudyConfig(family=HillsFamily(**fam), bo=settings, **kw)


def load(path, **overrides) -> StudyConfig:
    """Read a TOML file; keyword overrides (e.g. dims=(8, 12)) replace its fields."""
    with open(Path(path), "rb") as f:
        raw = tomllib.load(f)
    raw.update({k: v for k, v in overrides.items() if v is not None})
    return from_dict(raw)
