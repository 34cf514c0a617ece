"""Study configuration: a frozen dataclass loaded from TOML, validated, expanded into cells.

A cell is one set of static settings (acquisition name, optimiser, design, n_init, dims);
all its acquisition parameters and functions run as one vmapped computation.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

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
class StudyConfig:
    """Everything a study run needs. Field meanings are in the TOML files' comments."""

    name: str
    seed: int = 0
    dims: tuple = (1, 2, 3, 4, 5)
    num_functions: int = 100
    budget: int = 50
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
    # surrogate and acquisition optimisers (gp_jax.BOConfig fields)
    kernel: str = "matern52"
    fit_restarts: int = 8
    fit_steps: int = 100
    num_raw_samples: int = 4096
    num_restarts: int = 16
    num_steps: int = 50
    box_frac: float = 0.1
    num_samples_per_box: int = 2000
    num_restarts_per_box: int = 5
    # compute layout: at most max_runs_per_call runs per compiled call; chunk_size bounds
    # the acquisition evaluations held at once per run (None: all at once)
    max_runs_per_call: int = 4096
    chunk_size: int | None = None
    # stop starting new cells once the grid's wall time would pass this (None: no limit)
    max_minutes: float | None = None
    # function family
    family: HillsFamily = HillsFamily()

    def __post_init__(self):
        def fail(field, msg):
            raise ValueError(f"config field '{field}': {msg}")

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
        for a in self.acquisitions:
            if a not in ACQUISITIONS:
                fail("acquisitions", f"{a!r} not in {ACQUISITIONS}")
        for a in ACQUISITIONS:
            ps = getattr(self, f"{a}_params")
            if a in self.acquisitions and len(ps) == 0:
                fail(f"{a}_params", "must list at least one value")
            if any(p < 0 for p in ps):
                fail(f"{a}_params", f"values must be >= 0, got {ps}")
        for o in (*self.optimizers, self.init_optimizer):
            if o not in OPTIMIZERS:
                fail("optimizers", f"{o!r} not in {OPTIMIZERS}")
        for dsg in (*self.init_designs, self.sweep_design):
            if dsg not in DESIGNS:
                fail("init_designs", f"{dsg!r} not in {DESIGNS}")
        for n in (*self.init_n_inits, self.sweep_n_init):
            if not 1 <= n < self.budget:
                fail("init_n_inits", f"initial points must be in [1, budget), got {n}")
        if self.init_acquisition not in ACQUISITIONS:
            fail("init_acquisition", f"{self.init_acquisition!r} not in {ACQUISITIONS}")
        for f in ("fit_restarts", "fit_steps", "num_raw_samples", "num_restarts", "num_steps",
                  "num_samples_per_box", "num_restarts_per_box", "max_runs_per_call"):
            if getattr(self, f) < 1:
                fail(f, f"must be >= 1, got {getattr(self, f)}")
        if self.num_restarts > self.num_raw_samples:
            fail("num_restarts", "must not exceed num_raw_samples")
        if not 0.0 < self.box_frac <= 1.0:
            fail("box_frac", f"must be in (0, 1], got {self.box_frac}")
        if self.max_minutes is not None and not self.max_minutes > 0:
            fail("max_minutes", f"must be > 0 or absent, got {self.max_minutes}")
        if self.chunk_size is not None and self.chunk_size < 1:
            fail("chunk_size", f"must be >= 1 or absent, got {self.chunk_size}")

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
        return dataclasses.asdict(self)


def from_dict(raw: dict) -> StudyConfig:
    """Build a StudyConfig from a plain dict (TOML tables flattened as documented)."""
    raw = dict(raw)
    known = {f.name for f in dataclasses.fields(StudyConfig)}
    fam = raw.pop("family", {})
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ValueError(f"config field '{unknown[0]}': unknown field (known: {sorted(known)})")
    fam_known = {f.name for f in dataclasses.fields(HillsFamily)}
    bad = sorted(set(fam) - fam_known)
    if bad:
        raise ValueError(f"config field 'family.{bad[0]}': unknown field (known: {sorted(fam_known)})")
    if "name" not in raw:
        raise ValueError("config field 'name': required")
    kw = {}
    for k, v in raw.items():
        kw[k] = tuple(v) if isinstance(v, list) else v
    for k in ("seed", "num_functions", "budget", "sweep_n_init", "fit_restarts", "fit_steps",
              "num_raw_samples", "num_restarts", "num_steps", "num_samples_per_box",
              "num_restarts_per_box", "max_runs_per_call"):
        if k in kw and (not isinstance(kw[k], int) or isinstance(kw[k], bool)):
            raise ValueError(f"config field '{k}': must be an integer, got {kw[k]!r}")
    return StudyConfig(family=HillsFamily(**fam), **kw)


def load(path, **overrides) -> StudyConfig:
    """Read a TOML file; keyword overrides (e.g. dims=(8, 12)) replace its fields."""
    with open(Path(path), "rb") as f:
        raw = tomllib.load(f)
    raw.update({k: v for k, v in overrides.items() if v is not None})
    return from_dict(raw)
