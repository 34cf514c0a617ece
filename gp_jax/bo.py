"""Functional Bayesian optimisation: BOConfig (static), BOState (pytree), init / ask / tell, and one
round (`next_candidates`, then the objective, then `tell`) that `run_bo` scans on the device and
`mjx_hexa.learning.driver` runs from a host loop.

State buffers have the full budget as their size, so a whole run is one `lax.scan` over
rounds and `jax.vmap(lambda k: run_bo(config, f, bounds, k))(keys)` runs many at once.
Everything here is float64: run it inside `with gp_jax.float64():`.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from . import acquisition as acqm
from . import batch as batchm
from . import design as designm
from . import fit as fitm
from . import gp as gpm
from . import kernels as kern
from . import optimize as opt
from . import validation

_F64 = jnp.float64
OPTIMIZERS = ("global", "local")
BATCH_METHODS = ("kriging_believer", "constant_liar", "thompson")
CONDITIONINGS = ("none", "logistic")


def setting(default=dataclasses.MISSING, **limits):
    """A config field: its default and `check_type`'s choices / lo / hi / above, e.g.
    `budget: int = setting(50, lo=1)` (BOConfig's fields, the studies' fields)."""
    return dataclasses.field(default=default, metadata=limits)


@dataclasses.dataclass(frozen=True)
class BOConfig:
    """Static settings of a BO run (everything that fixes shapes or code paths).

    dims, budget (total observations incl. initial), n_init, q (points per round).
    acquisition in {"pi","ei","ucb","logei","logpi"}; acq_param is only the default of
    the live value state.acq_param (data). optimizer: "global" | "local" (the source's
    boxes of side box_frac * range around each observation). batch_method for q > 1:
    "kriging_believer" | "constant_liar" (liar = min observed) | "thompson".
    conditioning: "none" | "logistic" (S = 1 / (1 + exp(-l (r - r0))), r0 the best
    initial reward). Non-finite or flagged-failed observations get failure_value.
    GP fit: fit_restarts starts of fit_optimizer. "lbfgs" (the default): bounded L-BFGS on the log hyperparameters (`fit.fit_gp`), at most fit_steps + 1
    objective evaluations (Adam's cost), stopping earlier at fit_gtol / fit_ftol, inside
    fit_lengthscale_bounds, fit_variance_bounds and fit_noise_bounds (noise above
    noise_floor); it reaches the ML-II optimum (docs/gp_jax.md). fit_warm_start: restart 0
    starts from the hyperparameters of the previous round's fit (state.gp_params, kept by
    `propose` / `run_bo`) instead of the fixed default, so a few steps per round suffice; the
    other restarts are random. "adam" (the default before 2026-12-15, which the shipped study and
    CLI configs keep so that their committed results reproduce): fit_steps Adam steps at
    fit_learning_rate on the softplus-raw leaves; it can stop short of the optimum.
    """

    # fields that are only the defaults of data the state carries (`init` puts them there): code
    # that takes a state never reads them, so a traced round program does not depend on them
    # (mjx_hexa.learning.program_store leaves them out of its key)
    DATA_DEFAULTS = ("acq_param",)

    dims: int = setting(lo=1)
    budget: int = setting(50, lo=1)
    n_init: int = 10
    q: int = setting(1, lo=1)
    acquisition: str = setting("pi", choices=acqm.ACQUISITIONS)
    acq_param: float = setting(0.001, lo=0)
    optimizer: str = setting("global", choices=OPTIMIZERS)
    batch_method: str = setting("kriging_believer", choices=BATCH_METHODS)
    kernel: str = setting("matern52", choices=kern.KERNELS)
    mean_kind: str = setting("constant", choices=gpm.MEAN_KINDS)
    design: str = setting("lhs", choices=designm.DESIGNS)
    conditioning: str = setting("none", choices=CONDITIONINGS)
    logistic_l: float = setting(0.5, above=0)
    failure_value: float = -100.0
    noise_floor: float = setting(gpm.NOISE_FLOOR, above=0)
    fit_restarts: int = setting(8, lo=1)
    fit_steps: int = setting(100, lo=0)
    fit_learning_rate: float = setting(0.05, above=0)
    fit_optimizer: str = setting("lbfgs", choices=fitm.OPTIMIZERS)
    fit_warm_start: bool = False
    fit_gtol: float = setting(1e-5, lo=0)
    fit_ftol: float = setting(2.2e-9, lo=0)
    fit_lengthscale_bounds: tuple = fitm.LENGTHSCALE_BOUNDS
    fit_variance_bounds: tuple = fitm.VARIANCE_BOUNDS
    fit_noise_bounds: tuple = fitm.NOISE_BOUNDS
    lengthscale_prior: str = setting("none", choices=fitm.PRIORS)
    prior_params: tuple = (0.0, 1.0)
    num_raw_samples: int = setting(4096, lo=1)
    num_restarts: int = setting(16, lo=1)
    num_steps: int = setting(50, lo=0)
    box_frac: float = setting(0.1, above=0, hi=1)
    num_samples_per_box: int = setting(2000, lo=1)
    num_restarts_per_box: int = setting(5, lo=1)
    thompson_features: int = setting(1024, lo=1)
    thompson_candidates: int = setting(2048, lo=1)
    chunk_size: int | None = setting(None, lo=1)

    def __post_init__(self):
        """The one validation of BO settings (also of the CLI's [learn] and the studies' TOML keys):
        each field's type (ints stay ints, numbers become floats, lists become tuples) and its
        `setting` choices or limits (`check_type`), then the checks that join fields. Raises
        validation.FieldError naming the field."""
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, check_type(f.name, getattr(self, f.name), f.type, **f.metadata))
        for name in ("fit_lengthscale_bounds", "fit_variance_bounds", "fit_noise_bounds"):
            b = getattr(self, name)
            if len(b) != 2 or not 0.0 < b[0] <= b[1]:
                raise validation.FieldError(name, f"must be (lower, upper) with 0 < lower <= upper, got {b}")
        if not 1 <= self.n_init <= self.budget:
            raise validation.FieldError("n_init", f"must be in [1, budget={self.budget}], got {self.n_init}")
        if self.num_restarts > self.num_raw_samples:
            raise validation.FieldError("num_restarts", f"must be <= num_raw_samples = "
                                        f"{self.num_raw_samples}, got {self.num_restarts}")
        if len(self.prior_params) != 2:
            raise validation.FieldError("prior_params", f"must be 2 numbers, got {self.prior_params}")

    @property
    def num_rounds(self) -> int:
        """Rounds after the initial design (the last may be only partly stored)."""
        return math.ceil((self.budget - self.n_init) / self.q)


def check_type(name, v, kind: str, choices=None, lo=None, hi=None, above=None):
    """v as the annotated type `kind` of field `name` (int, float, str, bool, tuple[T, ...] of one of
    them, a bare tuple holding numbers, "T | tuple[T, ...]" (one value or a list of them), or any of
    them "| None"), one of `choices` and inside [lo, hi] (above: an excluded lower bound) where
    given, elementwise for a tuple; or FieldError.
    The one check of config values: BOConfig's fields, the CLI config's keys and the studies' fields."""
    if v is None and kind.endswith(" | None"):
        return v
    kind = kind.removesuffix(" | None")
    if " | " in kind:  # one value, or a list of them
        one, many = kind.split(" | ", 1)
        return check_type(name, v, many if isinstance(v, (tuple, list)) else one, choices, lo, hi, above)
    if kind.startswith("tuple"):
        if not isinstance(v, (tuple, list)):
            raise validation.FieldError(name, f"must be a list, got {v!r}")
        item = kind.removeprefix("tuple[").removesuffix(", ...]") if kind != "tuple" else "float"
        return tuple(check_type(f"{name}[{i}]", x, item, choices, lo, hi, above) for i, x in enumerate(v))
    if kind in ("bool", "str"):
        if not isinstance(v, (bool, np.bool_) if kind == "bool" else str):
            raise validation.FieldError(name, f"must be {'true or false' if kind == 'bool' else 'a string'}, "
                                        f"got {v!r}")
        v = bool(v) if kind == "bool" else v
    elif isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise validation.FieldError(name, f"must be a number, got {v!r}")
    elif not math.isfinite(v):
        raise validation.FieldError(name, f"must be finite, got {v!r}")
    elif kind == "int" and not float(v).is_integer():
        raise validation.FieldError(name, f"must be an integer, got {v!r}")
    else:
        v = int(v) if kind == "int" else float(v)
    if choices is not None:
        validation.check_choice(v, name, choices)
    if (lo is not None and v < lo) or (above is not None and v <= above) or (hi is not None and v > hi):
        limits = [f"{op} {b}" for op, b in ((">=", lo), (">", above), ("<=", hi)) if b is not None]
        raise validation.FieldError(name, f"must be {' and '.join(limits)}, got {v!r}")
    return v


def settings(exclude=("dims",)) -> dict:
    """{field: default} of the BOConfig fields a config file may set (all but `exclude`): the CLI's
    [learn] section and the studies' TOML keys are these, validated by `check_settings`."""
    return {f.name: f.default for f in dataclasses.fields(BOConfig) if f.name not in exclude}


def check_settings(values, exclude=("dims",)) -> dict:
    """BO settings from a config file (field -> value, a subset of `settings(exclude)`), checked by
    BOConfig's own validation. Returns every setting of `settings(exclude)`, defaults filled in and
    values normalised; an unknown name or a bad value raises FieldError naming the field."""
    allowed = settings(exclude)
    for name in values:
        if name not in allowed:
            raise validation.FieldError(name, f"is not a BO setting here; allowed: {sorted(allowed)}")
    config = BOConfig(**{"dims": 1, **values})
    return {name: getattr(config, name) for name in allowed}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class BOState:
    """All of a run's history in fixed-size buffers (size budget).

    X: (budget, d) original units (rows >= n_init hold the initial design until told);
    y_raw: (budget,) objective outputs as returned (may be NaN); y: (budget,) after the
    failure hook (the reward used by the metrics); y_model: (budget,) after conditioning
    (what the GP sees); mask, failed: (budget,) bool; obs_round: (budget,) int, round each
    row was observed in (0 = initial design, -1 = not yet); count, round: scalars;
    key; bounds (2, d); acq_param (xi or kappa, data); r0: logistic centre; gp_params:
    hyperparameters of the last fit (`propose` / `run_bo` keep them; the fixed default
    before any fit), the warm start of the next fit when config.fit_warm_start;
    fit_info: `fit.FitInfo` of the last fit (`FitInfo.empty()` before any);
    num_fit_failures: int, fits so far whose every restart ended non-finite (their round
    went on with the start hyperparameters). A host loop reads these two to report failures.
    """

    X: jax.Array
    y_raw: jax.Array
    y: jax.Array
    y_model: jax.Array
    mask: jax.Array
    failed: jax.Array
    obs_round: jax.Array
    count: jax.Array
    round: jax.Array
    key: jax.Array
    bounds: jax.Array
    acq_param: jax.Array
    r0: jax.Array
    gp_params: gpm.GPParams
    fit_info: fitm.FitInfo
    num_fit_failures: jax.Array


def init(config: BOConfig, bounds, key, initial_points=None, acq_param=None) -> BOState:
    """Empty state whose first n_init rows of X hold the initial design.

    initial_points: optional (k, d), k <= n_init, placed first (e.g. default gains).
    acq_param: optional override of config.acq_param (data: vmap over it freely).
    """
    validation.check_float64("bo.init")
    validation.check_bounds(bounds, config.dims)
    bounds = jnp.asarray(bounds, _F64)
    kd, key = jax.random.split(key)
    X0 = designm.initial_design(kd, config.design, config.n_init, bounds, initial_points)
    B, d = config.budget, config.dims
    # rows past the initial design hold the box centre until told
    centre = jnp.broadcast_to(0.5 * (bounds[0] + bounds[1]), (B - config.n_init, d))
    return BOState(
        X=jnp.concatenate([jnp.asarray(X0, _F64), centre]),
        y_raw=jnp.zeros((B,), _F64),
        y=jnp.zeros((B,), _F64),
        y_model=jnp.zeros((B,), _F64),
        mask=jnp.zeros((B,), bool),
        failed=jnp.zeros((B,), bool),
        obs_round=jnp.full((B,), -1, jnp.int32),
        count=jnp.zeros((), jnp.int32),
        round=jnp.zeros((), jnp.int32),
        key=key,
        bounds=bounds,
        acq_param=jnp.asarray(config.acq_param if acq_param is None else acq_param, _F64),
        r0=jnp.zeros((), _F64),
        gp_params=fitm.default_init(d, config.kernel, config.mean_kind, config.noise_floor),
        fit_info=fitm.FitInfo.empty(),
        num_fit_failures=jnp.zeros((), jnp.int32),
    )


def initial_points(config: BOConfig, state: BOState):
    """The initial design stored by `init`: (n_init, d)."""
    return state.X[: config.n_init]


def condition_outputs(config: BOConfig, y, mask, n_init: int):
    """Conditioning hook. Returns (y_model (n,), r0).

    "logistic": S = 1 / (1 + exp(-l (y - r0))), r0 = best y among the first n_init observed
    rows (SPEC section 4). "none": y_model = y, r0 = 0.
    """
    if config.conditioning == "none":
        return y, jnp.zeros((), _F64)
    first = (jnp.arange(y.shape[0]) < n_init) & mask
    r0 = jnp.max(jnp.where(first, y, -jnp.inf))
    r0 = jnp.where(jnp.isfinite(r0), r0, 0.0)
    return jax.nn.sigmoid(config.logistic_l * (y - r0)), r0


def tell(config: BOConfig, state: BOState, x, y, failed=None) -> BOState:
    """Record k observations x: (k, d), y: (k,), failed: optional (k,) bool.

    Non-finite y or failed=True rows are flagged failed and get config.failure_value
    (never NaN into the GP); y_raw keeps what was returned. A row of x with NaN/inf is
    flagged failed too and stored as given, but the GP never sees it (`model_mask`).
    Rows past the budget are dropped.
    """
    validation.check_float64("bo.tell")
    validation.check_matrix(x, "x", dims=config.dims)
    k = jnp.shape(x)[0]
    if not validation.is_traced(y):
        validation.check_vector(np.asarray(y), "y", length=k, finite=False)
    validation.check_in_bounds(x, state.bounds, "x")
    if failed is not None and not validation.is_traced(failed) and np.shape(failed) != (k,):
        raise ValueError(f"failed must have shape ({k},), got {np.shape(failed)}")
    x = jnp.asarray(x, _F64)
    y_raw = jnp.asarray(y).astype(_F64)
    bad = ~jnp.isfinite(y_raw) | ~jnp.all(jnp.isfinite(x), axis=1)
    if failed is not None:
        bad = bad | jnp.asarray(failed, bool)
    y_clean = jnp.where(bad, jnp.asarray(config.failure_value, _F64), y_raw)
    idx = state.count + jnp.arange(k)
    put = lambda buf, v: buf.at[idx].set(v, mode="drop")  # noqa: E731
    mask = put(state.mask, True)
    y_all = put(state.y, y_clean)
    y_model, r0 = condition_outputs(config, y_all, mask, config.n_init)
    return dataclasses.replace(
        state,
        X=put(state.X, x),
        y_raw=put(state.y_raw, y_raw),
        y=y_all,
        y_model=jnp.where(mask, y_model, 0.0),
        mask=mask,
        failed=put(state.failed, bad),
        obs_round=put(state.obs_round, jnp.broadcast_to(state.round, (k,)).astype(jnp.int32)),
        count=jnp.minimum(state.count + k, config.budget).astype(jnp.int32),
        round=state.round + 1,
        r0=r0,
    )


def model_mask(state: BOState):
    """(budget,) bool: the rows the GP is fitted to, the observed rows whose x is finite."""
    return state.mask & jnp.all(jnp.isfinite(state.X), axis=1)


def fit_model(config: BOConfig, state: BOState, key):
    """Fit the GP to the state's data. Returns (GPParams, X_unit, y_std, DataScaling)."""
    params, _, Xu, ys, scaling = fit_model_with_info(config, state, key)
    return params, Xu, ys, scaling


def fit_model_with_info(config: BOConfig, state: BOState, key):
    """`fit_model` plus the fit's `FitInfo`: (GPParams, FitInfo, X_unit, y_std, DataScaling).

    Fitted to the rows of `model_mask(state)`; rows of x with NaN/inf are moved to the box
    centre in X_unit (where the unobserved rows already are), so nothing non-finite is left.
    """
    gm = model_mask(state)
    finite_rows = jnp.all(jnp.isfinite(state.X), axis=1)
    X = jnp.where(finite_rows[:, None], state.X, 0.5 * (state.bounds[0] + state.bounds[1]))
    Xu, ys, scaling = gpm.prepare_data(X, state.y_model, gm, state.bounds)
    params, info = fitm.fit_gp(
        key, Xu, ys, gm,
        kernel_kind=config.kernel,
        num_restarts=config.fit_restarts,
        num_steps=config.fit_steps,
        learning_rate=config.fit_learning_rate,
        mean_kind=config.mean_kind,
        prior=config.lengthscale_prior,
        prior_params=config.prior_params,
        noise_floor=config.noise_floor,
        optimizer=config.fit_optimizer,
        init_params=state.gp_params if config.fit_warm_start else None,
        lengthscale_bounds=config.fit_lengthscale_bounds,
        variance_bounds=config.fit_variance_bounds,
        noise_bounds=config.fit_noise_bounds,
        gtol=config.fit_gtol,
        ftol=config.fit_ftol,
        return_info=True,
    )
    return params, info, Xu, ys, scaling


def make_maximizer(config: BOConfig):
    """(key, acq_fn, X_unit_buf, mask_buf) -> (x_unit (d,), value) for config.optimizer."""
    d = config.dims
    unit = jnp.stack([jnp.zeros(d, _F64), jnp.ones(d, _F64)])
    if config.optimizer == "global":
        return lambda key, acq, Xb, mb: opt.optimize_global(
            key, acq, unit, config.num_raw_samples, config.num_restarts, config.num_steps,
            chunk_size=config.chunk_size)
    return lambda key, acq, Xb, mb: opt.optimize_local(
        key, acq, Xb, mb, unit, config.box_frac, config.num_samples_per_box,
        config.num_restarts_per_box, config.num_steps, chunk_size=config.chunk_size)


def propose(config: BOConfig, state: BOState, key):
    """(candidates (q, d) in original units inside the bounds, state with the new fit).

    The returned state differs from `state` only in gp_params (the hyperparameters just
    fitted), fit_info and num_fit_failures: pass it on to `tell` so the next fit can
    warm-start from them and the failure count carries on.

    Fits the GP (restarts), builds the acquisition from the posterior and the incumbent
    (max of y_model), maximises it (q == 1) or proposes a batch (q > 1, config.batch_method).
    The "thompson" batch method searches the whole box regardless of config.optimizer.
    """
    validation.check_float64("bo.propose")
    if not validation.is_traced(state.count) and int(state.count) < 1:
        raise ValueError("state has no observations: tell the initial design before ask")
    kf, ka = jax.random.split(key)
    params, info, Xu, ys, scaling = fit_model_with_info(config, state, kf)
    gm = model_mask(state)
    maximize = make_maximizer(config)
    if config.q == 1:
        post = gpm.posterior(params, Xu, ys, gm)
        y_best = jnp.max(jnp.where(gm, ys, -jnp.inf))
        acq = acqm.make_acquisition(config.acquisition, post, y_best, state.acq_param)
        U = maximize(ka, acq, Xu, gm)[0][None, :]
    elif config.batch_method == "thompson":
        U = batchm.propose_batch_thompson(
            ka, params, Xu, ys, gm, config.q,
            num_features=config.thompson_features, num_candidates=config.thompson_candidates,
            num_steps=config.num_steps,
        )
    else:
        liar = "believer" if config.batch_method == "kriging_believer" else "min"
        U = batchm.propose_batch_greedy(
            ka, params, Xu, ys, gm, config.q, maximize, config.acquisition,
            state.acq_param, liar,
        )
    x = jnp.clip(scaling.from_unit(U), state.bounds[0], state.bounds[1])
    return x, dataclasses.replace(state, gp_params=params, fit_info=info,
                                  num_fit_failures=state.num_fit_failures + (~info.ok).astype(jnp.int32))


def ask(config: BOConfig, state: BOState, key):
    """Next candidates (q, d) in original units, inside the bounds (`propose` without the
    state update: with config.fit_warm_start, use `propose` to keep the fitted model)."""
    return propose(config, state, key)[0]


def next_candidates(config: BOConfig, state: BOState):
    """The first half of a BO round: split the state's key and propose. Returns (x (q, d), state)
    with the new key and fit; the round ends with `tell(config, state, x, y, failed)`."""
    key, sub = jax.random.split(state.key)
    return propose(config, dataclasses.replace(state, key=key), sub)


def _evaluate(objective, x):
    out = objective(x)
    if isinstance(out, (tuple, list)):
        y, failed = out
        return jnp.asarray(y).astype(_F64), jnp.asarray(failed, bool)
    return jnp.asarray(out).astype(_F64), None


def run_bo(config: BOConfig, objective, bounds, key, initial_points=None, acq_param=None) -> BOState:
    """A whole BO run: initial design, then config.num_rounds rounds of `next_candidates`, evaluate,
    `tell`, as one `lax.scan` (the device-side form of the host driver's loop).

    objective: batched, x (k, d) -> y (k,) or (y, failed); float32 outputs are cast to float64.
    Pure and jittable; vmap over key (or acq_param) for many independent runs.
    Returns the final BOState (the full history).
    """
    validation.check_float64("bo.run_bo")
    state = init(config, bounds, key, initial_points, acq_param)
    X0 = state.X[: config.n_init]
    y0, f0 = _evaluate(objective, X0)
    state = tell(config, state, X0, y0, f0)

    def round_(state, _):
        x, state = next_candidates(config, state)
        y, f = _evaluate(objective, x)
        return tell(config, state, x, y, f), None

    state, _ = jax.lax.scan(round_, state, None, length=config.num_rounds)
    return state


def run_random_search(config: BOConfig, objective, bounds, key) -> BOState:
    """Baseline with the same bookkeeping: config.budget uniform points, one round."""
    validation.check_float64("bo.run_random_search")
    state = init(config, bounds, key)
    X = designm.uniform(jax.random.fold_in(key, 1), config.budget, bounds)
    y, f = _evaluate(objective, X)
    return tell(config, state, X, y, f)


# --------------------------------------------------------------------------- metrics
def best_so_far(state: BOState):
    """y_n^+: (budget,) best y among the first n+1 observations (-inf before any)."""
    return jax.lax.cummax(jnp.where(state.mask, state.y, -jnp.inf))


def mean_seen(state: BOState):
    """Mean of the observed y (a safety figure)."""
    return jnp.sum(jnp.where(state.mask, state.y, 0.0)) / jnp.maximum(jnp.sum(state.mask), 1)


def worst_seen(state: BOState):
    return jnp.min(jnp.where(state.mask, state.y, jnp.inf))


def num_failures(state: BOState):
    return jnp.sum(state.failed & state.mask)


def best_observation(state: BOState):
    """(x_best (d,), y_best) among the observed rows."""
    i = jnp.argmax(jnp.where(state.mask, state.y, -jnp.inf))
    return state.X[i], state.y[i]


def metrics(state: BOState) -> dict:
    """All per-run metrics as a dict of arrays (vmap-friendly)."""
    return {
        "best_so_far": best_so_far(state),
        "best": jnp.max(jnp.where(state.mask, state.y, -jnp.inf)),
        "mean_seen": mean_seen(state),
        "worst_seen": worst_seen(state),
        "num_failures": num_failures(state),
    }
