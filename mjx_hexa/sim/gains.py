"""The 12 impedance gains: names, order, defaults, expert values, parameterisation and search spaces."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

GAIN_NAMES: tuple[str, ...] = (
    "Kt_xx", "Kt_yy", "Kt_zz",  # translational stiffness
    "Kr_xx", "Kr_yy", "Kr_zz",  # rotational stiffness
    "Kw_x", "Kw_y", "Kw_z",     # rotational damping
    "Kv_x", "Kv_y", "Kv_z",     # translational damping
)
NUM_GAINS = len(GAIN_NAMES)
GAIN_BOUNDS: tuple[float, float] = (0.01, 50.0)

# Source defaults (SPEC §3): translational stiffness 6 and damping 8 of the learning runs,
# rotational stiffness 3 and damping 0.5 of the controller defaults.
DEFAULT_GAINS = np.array([6, 6, 6, 3, 3, 3, 0.5, 0.5, 0.5, 8, 8, 8], dtype=np.float64)

# Expert intuition (SPEC §3, thesis §4.1.1), our choice of numbers: soft and lightly damped normal to
# the wall (x), stiff along it (y, z), stiffer and better damped in rotation than the defaults. The
# rotational values stay where the attitude loop is stable at 500 Hz with the 18 ms motor lag.
EXPERT_GAINS = np.array([3, 20, 20, 6, 6, 6, 0.8, 0.8, 0.8, 6, 12, 12], dtype=np.float64)

# A 12-D box whose rotational gains keep the attitude loop stable with the 18 ms motor lag
# (docs/simulation.md, "Attitude gains that stay stable"; checked on the fast task by
# benchmarks/stable_box.py): per gain (lower, upper), order of GAIN_NAMES.
STABLE_BOUNDS: tuple[tuple[float, ...], tuple[float, ...]] = (
    (1.0,) * 3 + (0.3,) * 3 + (0.3,) * 3 + (1.0,) * 3,
    (50.0,) * 3 + (12.0,) * 3 + (0.8,) * 3 + (50.0,) * 3,
)

PARAMETERISATIONS = ("source", "si")


def to_physical(gains: jnp.ndarray, mass_kg: float, inertia_kgm2, parameterisation: str = "source"):
    """Map learned gains (..., 12) to physical diagonal gains.

    "source": translational values are divided by the controller's mass (N/m, N s/m), rotational ones
    by the inertia diagonal (N m/rad, N m s/rad), as the thesis's controller did. "si": taken as is.

    A numpy array is mapped with numpy (in its own precision), anything else with jax.numpy.
    Returns:
      (kt, kr, kw, kv), each (..., 3).
    """
    if parameterisation not in PARAMETERISATIONS:
        raise ValueError(f"parameterisation: must be one of {PARAMETERISATIONS}, got {parameterisation!r}")
    xp = np if isinstance(gains, np.ndarray) else jnp  # host arrays stay numpy (float64 exports)
    g = xp.asarray(gains)
    kt, kr, kw, kv = g[..., 0:3], g[..., 3:6], g[..., 6:9], g[..., 9:12]
    if parameterisation == "source":
        j = xp.asarray(inertia_kgm2, g.dtype)
        kt, kr, kw, kv = kt / mass_kg, kr / j, kw / j, kv / mass_kg
    return kt, kr, kw, kv


@dataclasses.dataclass(frozen=True)
class SearchSpace:
    """A reduced set of learned gains; the others stay at `base`.

    `columns[j]` lists the indices of the 12-vector that learned value j sets (ties share a value).
    bounds: (lower, upper) of every learned value, or ((lower_1, ..), (upper_1, ..)), one per value.
    """

    name: str
    names: tuple[str, ...]
    columns: tuple[tuple[int, ...], ...]
    base: tuple[float, ...] = tuple(DEFAULT_GAINS)
    bounds: tuple[float, float] = GAIN_BOUNDS

    @property
    def dim(self) -> int:
        return len(self.names)

    def lower_upper(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = (np.broadcast_to(np.asarray(b, np.float64), (self.dim,)).copy() for b in self.bounds)
        return lo, hi

    def expansion(self) -> tuple[np.ndarray, np.ndarray]:
        """(P, b) with full = b + z @ P^T: P (12, dim) of 0/1, b the fixed gains (learned ones zeroed)."""
        p = np.zeros((NUM_GAINS, self.dim))
        b = np.array(self.base, dtype=np.float64)
        for j, cols in enumerate(self.columns):
            p[list(cols), j] = 1.0
            b[list(cols)] = 0.0
        return p, b

    def expand(self, z: jnp.ndarray) -> jnp.ndarray:
        """Learned values z (..., dim) -> full gains (..., 12)."""
        p, b = self.expansion()
        z = jnp.asarray(z)
        return jnp.asarray(b, z.dtype) + z @ jnp.asarray(p.T, z.dtype)

    def learned_mask(self) -> np.ndarray:
        """(12,) 1 on the first column of each learned value, so that the reward's gains term
        (a masked mean over the 12 gains) is the mean of the learned values (SPEC §4)."""
        m = np.zeros(NUM_GAINS)
        m[[cols[0] for cols in self.columns]] = 1.0
        return m

    def project(self, gains) -> np.ndarray:
        """Full gains (..., 12) -> learned values (..., dim) (first column of each tie)."""
        g = np.asarray(gains)
        return g[..., [cols[0] for cols in self.columns]]


def _space(name, spec):
    names = tuple(n for n, _ in spec)
    cols = tuple(tuple(GAIN_NAMES.index(c) for c in cs) for _, cs in spec)
    return SearchSpace(name=name, names=names, columns=cols)


SEARCH_SPACES: dict[str, SearchSpace] = {
    # Thesis 2D: (Kt_xx, Kt_yy) with Kt_zz tied to Kt_yy.
    "2d": _space("2d", [("Kt_xx", ["Kt_xx"]), ("Kt_yy", ["Kt_yy", "Kt_zz"])]),
    # Thesis 4D: adds (Kv_x, Kv_y) with Kv_z tied to Kv_y.
    "4d": _space(
        "4d",
        [("Kt_xx", ["Kt_xx"]), ("Kt_yy", ["Kt_yy", "Kt_zz"]),
         ("Kv_x", ["Kv_x"]), ("Kv_y", ["Kv_y", "Kv_z"])],
    ),
    "12d": _space("12d", [(n, [n]) for n in GAIN_NAMES]),
    # All 12 inside STABLE_BOUNDS (the safe learner's default box; the thesis's spaces keep GAIN_BOUNDS).
    "12d_stable": dataclasses.replace(_space("12d_stable", [(n, [n]) for n in GAIN_NAMES]),
                                      bounds=STABLE_BOUNDS),
}


def search_space(name: str) -> SearchSpace:
    if name not in SEARCH_SPACES:
        raise ValueError(f"search_space: unknown {name!r}; allowed: {sorted(SEARCH_SPACES)}")
    return SEARCH_SPACES[name]
