"""Safe acquisition step: maximise the usual acquisition only where P(safe) >= 1 - delta, inside
boxes around the best safe observations (a region that grows with every safe observation), and
fall back to the most probably safe candidate when none passes.

Model space (unit-cube inputs, standardised rewards) in `maximize_safe` / `propose_safe_batch`;
`propose_safe` and `run_safe_bo` are thin adaptors to `bo.BOConfig` / `bo.BOState`, and `SafeState`
with `init_safe` / `next_safe_candidates` / `tell_safe` is the safe method's state and round for a
host loop (`mjx_hexa.learning.driver`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from . import acquisition as acqm
from . import batch as batchm
from . import bo, validation
from . import coordinates as coordm
from . import design as designm
from . import fit as fitm
from . import gp as gpm
from . import kernels as kern
from . import optimize as opt
from . import safety as safem

_F64 = jnp.float64
SAFETY_HYPERPARAMETERS = ("fixed", "fit")
COORDINATES = ("linear", "log")
BATCH_DELTA = ("per_pick", "split")
BOX_SAMPLING = ("uniform", "shells")


@dataclasses.dataclass(frozen=True)
class SafeSearchConfig:
    """Static settings of the safe step (delta and box_frac are only the defaults of data arguments).

    delta: allowed probability that a proposal is unsafe (P(safe) >= 1 - delta), in (0, 0.5).
    box_frac: side of each search box as a fraction of the unit cube, (0, 1]; boxes are centred on
      the max_centres best safe observations (by reward), so the region grows as safe points are
      observed near its edge (SafeOpt's expansion, with boxes in place of a Lipschitz bound).
    num_samples_per_box, num_restarts_per_box, num_steps, learning_rate: the search in each box
      (random samples, the best feasible ones refined by projected Adam that keeps its best
      feasible iterate).
    box_sampling: where a box's samples lie. "uniform" (default): uniform in the box. "shells":
      sample j is the centre plus a uniform box offset shrunk by 16^(-j / (samples - 1)), so the
      samples fill shells from the box's edge down to 1/16 of it. In many dimensions a uniform
      sample lies about sqrt(d / 3) half-sides from the centre, where a short margin lengthscale
      vouches for nothing; with no feasible sample the box's best candidate is its centre, an
      observed point, and the search repeats it. Shells also let the search sit closer to the
      edge of P(safe) >= 1 - delta: on the hexarotor's 4-D fast task they raised the failures
      from 0.14 to 1.10 per 50-episode run (docs/study_hexarotor.md).
    line_steps: 0 (default: off) or L >= 1: each box also gets L candidates on the segment from its
      centre to its sample of highest acquisition (whatever its P(safe)), at 1/2, 1/4, ... 2^-L of
      the way. Where no box sample passes P(safe) >= 1 - delta but the centre does, the search then
      steps as far toward the most promising sample as the margin GP vouches for, instead of
      repeating the centre (an observed point: its episode teaches nothing new). Like shells, this
      puts picks on the edge of P(safe) >= 1 - delta: on the hexarotor's 4-D fast task L = 8
      raised the failures from 0.19 to 1.57 per 50-episode run and did not speed the start; in
      12-D it helped about as much as shells (docs/study_hexarotor.md, "line steps").
    safety_hyperparameters: "fixed" (default): the safety GP keeps safety_lengthscale (unit-cube
      units: one number for every dimension, or a tuple of one per dimension, e.g. cautious along
      the gain the margin varies with and bold along the others), safety_variance (of margin /
      RMS margin) and safety_noise, as SafeOpt assumes a known kernel: an ML-II fit to a handful
      of mostly safe points tends to long lengthscales, i.e. over-confidence, and costs a fit per
      round. "fit": ML-II
      (`safety.fit_safety_model`, safety_fit_* settings) with restart 0 at those values.
    safety_fit_until: with "fit", fit only while fewer than this many episodes are observed and
      keep the fixed values after (0: fit every round). A bold model while the safe set is far
      from its edge, a cautious one once the search closes on it.
    nonfinite_margin: the margin stored for a NaN/inf margin (the row is flagged failed); margins
      are best normalised to about [-1, 1].
    failed_margin_floor: in [-1, 0): what the safety GP is told of a failed row is at least this
      (-1, default: the margins as observed). The hexarotor's margin of a failed episode is the
      share of the episode it lost, about -0.93 for the usual early loss of contact, while a safe
      episode near the edge reads about 0: a cliff at the edge that a GP regression rings at. A
      floor such as -0.05 says "failed, just past the edge" instead.
    coordinates: what the GPs and the boxes see: "linear" (the box scaled to the unit cube) or
      "log" (`coordinates.log_to_unit`: equal ratios are equal steps; needs bounds > 0), e.g. for
      gains that span decades.
    batch_delta: how delta holds for q > 1 proposals a round. "per_pick" (default): each pick has
      P(safe) >= 1 - delta on its own; the margin GP is not fantasised between picks, so a round
      at the edge of the safe set may expect up to q * delta failures. "split": each pick has
      P(safe) >= 1 - delta / q, so that P(any pick of the round fails) <= delta (the union bound).
    Bad values raise validation.FieldError naming the field ("SafeSearchConfig.<name>") and the
    allowed range; `check_settings` is the same validation for a config file's keys.
    """

    # only the defaults of the state's live delta and box_frac (`init_safe`): as BOConfig.DATA_DEFAULTS
    DATA_DEFAULTS = ("delta", "box_frac")

    delta: float = 0.05
    box_frac: float = 0.2
    max_centres: int = 16
    num_samples_per_box: int = 256
    num_restarts_per_box: int = 2
    num_steps: int = 30
    learning_rate: float = 0.05
    safety_kernel: str = "matern52"
    safety_hyperparameters: str = "fixed"
    safety_lengthscale: float | tuple[float, ...] = 0.2  # one for every dimension, or one per dimension
    safety_variance: float = 1.0
    safety_noise: float = 1e-4
    safety_fit_restarts: int = 4
    safety_fit_steps: int = 100
    safety_fit_optimizer: str = "lbfgs"
    safety_fit_until: int = 0
    safety_lengthscale_bounds: tuple = safem.LENGTHSCALE_BOUNDS
    safety_variance_bounds: tuple = safem.VARIANCE_BOUNDS
    nonfinite_margin: float = -1.0
    coordinates: str = "linear"
    batch_delta: str = "per_pick"
    box_sampling: str = "uniform"
    line_steps: int = 0
    failed_margin_floor: float = -1.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, bo.check_type(f"SafeSearchConfig.{f.name}", getattr(self, f.name),
                                                           f.type))
        safem.check_delta(self.delta, "SafeSearchConfig.delta")
        _check_box_frac(self.box_frac, "SafeSearchConfig.box_frac")
        for name in ("max_centres", "num_samples_per_box", "num_restarts_per_box", "safety_fit_restarts"):
            if int(getattr(self, name)) < 1:
                raise validation.FieldError(f"SafeSearchConfig.{name}", f"must be >= 1, got {getattr(self, name)}")
        for name in ("num_steps", "safety_fit_steps", "safety_fit_until", "line_steps"):
            if getattr(self, name) < 0:
                raise validation.FieldError(f"SafeSearchConfig.{name}", f"must be >= 0, got {getattr(self, name)}")
        validation.check_choice(self.coordinates, "SafeSearchConfig.coordinates", COORDINATES)
        validation.check_choice(self.batch_delta, "SafeSearchConfig.batch_delta", BATCH_DELTA)
        validation.check_choice(self.box_sampling, "SafeSearchConfig.box_sampling", BOX_SAMPLING)
        if not self.learning_rate > 0:
            raise validation.FieldError("SafeSearchConfig.learning_rate", f"must be > 0, got {self.learning_rate}")
        for name in ("safety_lengthscale_bounds", "safety_variance_bounds"):
            b = getattr(self, name)
            if len(b) != 2 or not 0.0 < b[0] <= b[1]:
                raise validation.FieldError(f"SafeSearchConfig.{name}",
                                            f"must be (lower, upper) with 0 < lower <= upper, got {b}")
        validation.check_choice(self.safety_kernel, "SafeSearchConfig.safety_kernel", kern.KERNELS)
        validation.check_choice(self.safety_hyperparameters, "SafeSearchConfig.safety_hyperparameters",
                                SAFETY_HYPERPARAMETERS)
        for name in ("safety_lengthscale", "safety_variance", "safety_noise"):
            v = np.asarray(getattr(self, name), float)
            if v.size == 0 or not (np.all(np.isfinite(v)) and np.all(v > 0)):
                raise validation.FieldError(f"SafeSearchConfig.{name}",
                                            f"must be finite and > 0, got {getattr(self, name)}")
        if self.safety_noise <= gpm.NOISE_FLOOR:
            raise validation.FieldError("SafeSearchConfig.safety_noise",
                                        f"must exceed the noise floor {gpm.NOISE_FLOOR}, got {self.safety_noise}")
        validation.check_choice(self.safety_fit_optimizer, "SafeSearchConfig.safety_fit_optimizer",
                                fitm.OPTIMIZERS)
        if not -1.0 <= self.failed_margin_floor < 0.0:
            raise validation.FieldError("SafeSearchConfig.failed_margin_floor",
                                        f"must be in [-1, 0), got {self.failed_margin_floor}")
        if not np.isfinite(self.nonfinite_margin) or self.nonfinite_margin >= 0:
            raise validation.FieldError("SafeSearchConfig.nonfinite_margin",
                                        f"must be finite and < 0, got {self.nonfinite_margin}")


def settings() -> dict:
    """{field: default} of every SafeSearchConfig field: the keys a config file's safe section may set."""
    return {f.name: f.default for f in dataclasses.fields(SafeSearchConfig)}


def check_settings(values) -> dict:
    """Safe-search settings from a config file (a subset of `settings()`), checked by SafeSearchConfig's
    own validation. Returns every setting, defaults filled in and values normalised; an unknown name
    or a bad value raises validation.FieldError whose field is the bare setting name."""
    for name in values:
        if name not in settings():
            raise validation.FieldError(name, f"is not a safe-search setting; allowed: {sorted(settings())}")
    try:
        config = SafeSearchConfig(**values)
    except validation.FieldError as e:
        raise validation.FieldError(e.field.removeprefix("SafeSearchConfig."), e.reason) from None
    return {name: getattr(config, name) for name in settings()}


def _check_box_frac(box_frac, name="box_frac"):
    if validation.is_traced(box_frac):
        return
    b = np.asarray(box_frac, np.float64)
    if b.shape != () or not 0.0 < float(b) <= 1.0:
        raise validation.FieldError(name, f"must be a scalar in (0, 1], got {box_frac!r}")


@dataclasses.dataclass(frozen=True)
class SafeStepInfo:
    """What a safe step did. p_safe: (q,) P(safe) of the proposals under the safety GP;
    feasible: (q,) bool, p_safe >= 1 - delta (False: the fallback, the most probably safe candidate,
    was taken); num_centres: () boxes in the search region; safety_fit: the safety fit's FitInfo."""

    p_safe: jax.Array
    feasible: jax.Array
    num_centres: jax.Array
    safety_fit: fitm.FitInfo


jax.tree_util.register_dataclass(
    SafeStepInfo, data_fields=["p_safe", "feasible", "num_centres", "safety_fit"], meta_fields=[]
)


def region_centres(X, score, safe, margin, mask, max_centres: int):
    """Centres of the search boxes: the max_centres safe rows of X: (n, d) with the highest score: (n,).

    With no safe row, the observed rows with the highest margin (the least unsafe) stand in, so the
    step still returns the most probably safe point it can find. Returns (C (k, d), valid (k,) bool),
    k = min(max_centres, n).
    """
    safe = jnp.asarray(safe, bool)
    mask = jnp.asarray(mask, bool)
    rank = jnp.where(jnp.any(safe), jnp.where(safe, score, -jnp.inf), jnp.where(mask, margin, -jnp.inf))
    rank = jnp.where(jnp.isnan(rank), -jnp.inf, rank)
    k = min(int(max_centres), X.shape[0])
    v, idx = jax.lax.top_k(rank, k)
    return jnp.asarray(X, _F64)[idx], v > -jnp.inf


def maximize_safe(
    key,
    acq_fn,
    safety: safem.SafetyModel,
    delta,
    centres,
    centres_valid,
    box_frac,
    num_samples_per_box: int = 256,
    num_restarts_per_box: int = 2,
    num_steps: int = 30,
    learning_rate=0.05,
    box_sampling: str = "uniform",
    line_steps: int = 0,
):
    """max acq_fn(x) subject to P(safe | x) >= 1 - delta, x in the boxes around `centres`.

    Args: acq_fn: x (d,) -> scalar (unit cube); centres: (k, d) unit cube, centres_valid: (k,) bool;
      delta, box_frac, learning_rate: data. Each valid centre is itself a candidate. box_sampling:
      "uniform" or "shells", line_steps: the candidates toward each box's best sample
      (SafeSearchConfig.box_sampling, line_steps).
    Returns (x (d,), value): value is the acquisition at x, or -inf when no candidate passed and x
    is the fallback, the candidate with the highest P(safe).
    """
    safem.check_delta(delta)
    _check_box_frac(box_frac)
    validation.check_choice(box_sampling, "box_sampling", BOX_SAMPLING)
    centres = jnp.asarray(centres, _F64)
    valid = jnp.asarray(centres_valid, bool)
    k, d = centres.shape
    unit = jnp.stack([jnp.zeros(d, _F64), jnp.ones(d, _F64)])
    lo, hi = opt.local_boxes(centres, unit, box_frac)
    s = num_samples_per_box
    U = jax.random.uniform(key, (k, s, d), _F64)
    P = lo[:, None, :] + U * (hi - lo)[:, None, :]
    if box_sampling == "shells":  # shrink sample j's offset by 16^(-j / (s - 1)): edge to 1/16 (the box is convex)
        shrink = 16.0 ** (-jnp.arange(s, dtype=_F64) / max(s - 1, 1))
        P = centres[:, None, :] + shrink[None, :, None] * (P - centres[:, None, :])
    P = P.at[:, 0, :].set(centres)
    acq = opt.evaluate_batch(acq_fn, P.reshape(-1, d)).reshape(k, s)
    if line_steps > 0:  # toward each box's most promising sample, 1/2 .. 2^-L of the way (inside the box)
        target = jnp.take_along_axis(P, jnp.argmax(acq, axis=1)[:, None, None], axis=1)  # (k, 1, d)
        t = 0.5 ** jnp.arange(1, line_steps + 1, dtype=_F64)
        line = centres[:, None, :] + t[None, :, None] * (target - centres[:, None, :])
        P = jnp.concatenate([P, line], axis=1)
        acq = jnp.concatenate([acq, opt.evaluate_batch(acq_fn, line.reshape(-1, d)).reshape(k, line_steps)], 1)
        s = s + line_steps
    flat = P.reshape(-1, d)
    threshold = jnp.log1p(-jnp.asarray(delta, _F64))
    log_p = safem.log_probability_safe(safety, flat)
    in_region = jnp.repeat(valid, s)
    ok = (log_p >= threshold) & in_region
    vals = jnp.where(ok.reshape(k, s), acq, -jnp.inf)
    r = min(num_restarts_per_box, s)
    _, idx = jax.lax.top_k(vals, r)
    starts = jnp.take_along_axis(P, idx[..., None], axis=1)  # (k, r, d)

    def constrained(x):
        feasible = safem.log_probability_safe(safety, x[None, :])[0] >= threshold
        return jnp.where(feasible, acq_fn(x), -jnp.inf)

    def refine_box(starts_b, lo_b, hi_b):
        return jax.vmap(lambda x0: opt.projected_ascent(constrained, x0, lo_b, hi_b, num_steps, learning_rate))(
            starts_b)

    xb, vb = jax.vmap(refine_box)(starts, lo, hi)  # (k, r, d), (k, r)
    vb = jnp.where(valid[:, None], vb, -jnp.inf).reshape(-1)
    best = jnp.argmax(vb)
    b = best // r
    x_best = jnp.clip(xb.reshape(-1, d)[best], lo[b], hi[b])
    found = vb[best] > -jnp.inf
    x_safest = flat[jnp.argmax(jnp.where(in_region, log_p, -jnp.inf))]
    return jnp.where(found, x_best, x_safest), jnp.where(found, vb[best], -jnp.inf)


def propose_safe_batch(
    key,
    params: gpm.GPParams,
    X,
    y,
    reward_mask,
    safety: safem.SafetyModel,
    delta,
    centres,
    centres_valid,
    q: int,
    acquisition: str = "logei",
    acq_param=0.0,
    box_frac=0.2,
    num_samples_per_box: int = 256,
    num_restarts_per_box: int = 2,
    num_steps: int = 30,
    learning_rate=0.05,
    box_sampling: str = "uniform",
    line_steps: int = 0,
):
    """q safe proposals in the unit cube: (U (q, d), p_safe (q,)).

    Reward GP: params on X: (n, d), y: (n,) standardised, reward_mask: (n,) (the rows it is fitted
    to; failed rows are best left out, the safety GP carries them). The acquisition
    (`make_acquisition(acquisition, ...)`, incumbent = best y on reward_mask) is maximised by
    `maximize_safe`; q > 1 is the Kriging believer (`batch.propose_batch_greedy`): each pick is
    fantasised at the reward mean, the safety GP and the region stay as observed (no fantasy
    vouches for safety).
    """
    safem.check_delta(delta)
    validation.check_choice(acquisition, "acquisition", acqm.ACQUISITIONS)
    X = jnp.asarray(X, _F64)
    y = jnp.asarray(y, _F64)
    reward_mask = jnp.asarray(reward_mask, bool)

    def maximize(k, acq, Xb, mb):
        return maximize_safe(k, acq, safety, delta, centres, centres_valid, box_frac, num_samples_per_box,
                             num_restarts_per_box, num_steps, learning_rate, box_sampling, line_steps)

    if q == 1:
        post = gpm.posterior(params, X, y, reward_mask)
        y_best = jnp.max(jnp.where(reward_mask, y, -jnp.inf))
        acq = acqm.make_acquisition(acquisition, post, jnp.where(jnp.isfinite(y_best), y_best, 0.0), acq_param)
        U = maximize(key, acq, X, reward_mask)[0][None, :]
    else:
        U = batchm.propose_batch_greedy(key, params, X, y, reward_mask, q, maximize, acquisition, acq_param,
                                        "believer")
    return U, safem.probability_safe(safety, U)


# --------------------------------------------------------------------------- BOConfig / BOState adaptors
def check_lengthscale(safe: SafeSearchConfig, dims: int) -> None:
    """A per-dimension safety_lengthscale must have `dims` entries (FieldError naming the field)."""
    ls = safe.safety_lengthscale
    if isinstance(ls, tuple) and len(ls) != dims:
        raise validation.FieldError("SafeSearchConfig.safety_lengthscale",
                                    f"must be one number or {dims} (one per dimension), got {len(ls)}: {list(ls)}")


def fit_safety(safe: SafeSearchConfig, key, X_unit, margin, mask):
    """The safety GP of `safe`'s settings on a buffer X_unit: (n, d), margin: (n,), mask: (n,):
    (SafetyModel, FitInfo) (`FitInfo.empty()` for fixed hyperparameters; with safety_fit_until,
    the fitted model while fewer than that many rows are observed, the fixed one after)."""
    d = jnp.shape(X_unit)[1]
    check_lengthscale(safe, d)
    start = safem.default_params(d, safe.safety_kernel, safe.safety_lengthscale, safe.safety_variance,
                                 safe.safety_noise)
    if safe.safety_hyperparameters == "fixed":
        return safem.condition_safety_model(start, X_unit, margin, mask), fitm.FitInfo.empty()
    fitted, info = safem.fit_safety_model(
        key, X_unit, margin, mask, kernel_kind=safe.safety_kernel, num_restarts=safe.safety_fit_restarts,
        num_steps=safe.safety_fit_steps, optimizer=safe.safety_fit_optimizer,
        lengthscale_bounds=safe.safety_lengthscale_bounds, variance_bounds=safe.safety_variance_bounds,
        init_params=start, return_info=True,
    )
    if safe.safety_fit_until == 0:
        return fitted, info
    early = jnp.sum(jnp.asarray(mask, bool)) < safe.safety_fit_until
    fixed = safem.condition_safety_model(start, X_unit, margin, mask)
    return jax.tree_util.tree_map(lambda a, b: jnp.where(early, a, b), fitted, fixed), info


def propose_safe(config: bo.BOConfig, safe: SafeSearchConfig, state: bo.BOState, margin, key, delta=None,
                 box_frac=None):
    """The safe counterpart of `bo.propose`: (x (q, d) original units, state with the reward fit, SafeStepInfo).

    margin: (budget,) the safety margin of each row of the state's buffers (> 0 safe), aligned with
    state.X. The reward GP is fitted (config's settings) to the observed rows that did not fail;
    the safety GP to every observed row, both in `safe.coordinates`. delta, box_frac: data,
    defaults from `safe`; with safe.batch_delta == "split" each of the q picks is held to delta / q.
    config.optimizer, batch_method and num_* settings are not used: the safe search replaces them.
    """
    if not validation.is_traced(state.count) and int(state.count) < 1:
        raise ValueError("state has no observations: tell the initial design before propose_safe")
    if not validation.is_traced(margin) and np.shape(margin) != (config.budget,):
        raise ValueError(f"margin must have shape ({config.budget},) = (budget,), got {np.shape(margin)}")
    delta = safe.delta if delta is None else delta
    box_frac = safe.box_frac if box_frac is None else box_frac
    safem.check_delta(delta)
    _check_box_frac(box_frac)
    if safe.batch_delta == "split":
        delta = jnp.asarray(delta, _F64) / config.q
    kf, ks, ka = jax.random.split(key, 3)
    model = to_model_coordinates(safe, state)
    reward_state = dataclasses.replace(model, mask=model.mask & ~model.failed)
    params, info, Xu, ys, scaling = bo.fit_model_with_info(config, reward_state, kf)
    gm = bo.model_mask(model)
    margin = jnp.asarray(margin, _F64)
    margin = jnp.where(gm & jnp.isfinite(margin), margin, jnp.where(gm, safe.nonfinite_margin, 0.0))
    told = margin  # the default floor -1 leaves every margin as observed (nonfinite_margin may lie below it)
    if safe.failed_margin_floor > -1.0:
        told = jnp.where(state.failed, jnp.maximum(margin, safe.failed_margin_floor), margin)
    safety, safety_info = fit_safety(safe, ks, Xu, told, gm)
    reward_mask = bo.model_mask(reward_state)
    safe_rows = safem.safe_observations(margin, gm, state.failed)
    centres, valid = region_centres(Xu, ys, safe_rows, margin, gm, safe.max_centres)
    U, p = propose_safe_batch(
        ka, params, Xu, ys, reward_mask, safety, delta, centres, valid, config.q, config.acquisition,
        state.acq_param, box_frac, safe.num_samples_per_box, safe.num_restarts_per_box, safe.num_steps,
        safe.learning_rate, safe.box_sampling, safe.line_steps,
    )
    x = from_model_coordinates(safe, jnp.clip(scaling.from_unit(U), model.bounds[0], model.bounds[1]),
                               state.bounds)
    new_state = dataclasses.replace(state, gp_params=params, fit_info=info,
                                    num_fit_failures=state.num_fit_failures + (~info.ok).astype(jnp.int32))
    step = SafeStepInfo(p, p >= 1.0 - jnp.asarray(delta, _F64), jnp.sum(valid).astype(jnp.int32), safety_info)
    return x, new_state, step


def store_margin(safe: SafeSearchConfig, state: bo.BOState, margin_buf, margin):
    """Write margin: (k,) into margin_buf: (budget,) at the rows the next `bo.tell` fills (call it with
    the state before that tell). NaN/inf become safe.nonfinite_margin. Returns the new buffer."""
    m = jnp.asarray(margin).astype(_F64)
    m = jnp.where(jnp.isfinite(m), m, safe.nonfinite_margin)
    idx = state.count + jnp.arange(m.shape[0])
    return jnp.asarray(margin_buf, _F64).at[idx].set(m, mode="drop")


def evaluate_safe(objective, x):
    """objective(x) -> (y, margin) or (y, margin, failed); returns (y, margin, failed) with failed
    = the given flag, or margin <= 0 / non-finite when none is given."""
    out = objective(x)
    if len(out) == 3:
        y, m, failed = out
        failed = jnp.asarray(failed, bool)
    else:
        y, m = out
        failed = None
    y = jnp.asarray(y).astype(_F64)
    m = jnp.asarray(m).astype(_F64)
    unsafe = ~(m > 0.0)
    return y, m, unsafe if failed is None else failed | ~jnp.isfinite(m)


def run_safe_bo(config: bo.BOConfig, safe: SafeSearchConfig, objective, bounds, key, initial_points=None,
                delta=None, box_frac=None, acq_param=None):
    """A whole safe BO run (the reference loop): initial design, then config.num_rounds safe rounds.

    objective: batched x (k, d) -> (y (k,), margin (k,)) or (y, margin, failed). Start from known
    safe points: initial_points (k, d) with k == config.n_init (otherwise the rest of the initial
    design is space-filling and may be unsafe). Failed rows score config.failure_value in y (as in
    `bo.tell`); the reward GP leaves them out. Pure and jittable; vmap over key, delta, box_frac.
    Returns (BOState, margin (budget,), SafeStepInfo stacked over rounds: leaves (num_rounds, ...)).
    """
    validation.check_bounds(bounds, config.dims)
    state = bo.init(config, bounds, key, initial_points, acq_param)
    margin_buf = jnp.zeros((config.budget,), _F64)
    X0 = bo.initial_points(config, state)
    y0, m0, f0 = evaluate_safe(objective, X0)
    margin_buf = store_margin(safe, state, margin_buf, m0)
    state = bo.tell(config, state, X0, y0, f0)

    def round_(carry, _):
        state, margin_buf = carry
        k, sub = jax.random.split(state.key)
        state = dataclasses.replace(state, key=k)
        x, state, step = propose_safe(config, safe, state, margin_buf, sub, delta, box_frac)
        y, m, f = evaluate_safe(objective, x)
        margin_buf = store_margin(safe, state, margin_buf, m)
        return (bo.tell(config, state, x, y, f), margin_buf), step

    (state, margin_buf), steps = jax.lax.scan(round_, (state, margin_buf), None, length=config.num_rounds)
    return state, margin_buf, steps


def best_safe(state: bo.BOState):
    """(x (d,), y) of the best observed row that did not fail (y = -inf when every row failed)."""
    ok = state.mask & ~state.failed
    i = jnp.argmax(jnp.where(ok, state.y, -jnp.inf))
    return state.X[i], jnp.where(jnp.any(ok), state.y[i], -jnp.inf)


# --------------------------------------------------------------------------- coordinates
def to_model_coordinates(safe: SafeSearchConfig, state: bo.BOState) -> bo.BOState:
    """The state as the GPs see it: as is ("linear"), or with log X and log bounds ("log"), whose
    linear scaling to the unit cube is `coordinates.log_to_unit`."""
    if safe.coordinates == "linear":
        return state
    return dataclasses.replace(state, X=jnp.log(state.X), bounds=jnp.log(state.bounds))


def from_model_coordinates(safe: SafeSearchConfig, x, bounds):
    """Points x (..., d) of the model coordinates back in original units, inside bounds (2, d)."""
    if safe.coordinates == "linear":
        return x
    return jnp.clip(jnp.exp(x), bounds[0], bounds[1])


# --------------------------------------------------------------------------- the safe method's state and round
@dataclasses.dataclass(frozen=True)
class SafeState(bo.BOState):
    """A BOState with what the safe method keeps besides: margin: (budget,) the safety margin of
    each row (> 0 safe); p_safe: (budget,) P(safe) the safety GP predicted for each row when it was
    proposed (NaN for the initial design); delta, box_frac: () the live settings (data)."""

    margin: jax.Array
    p_safe: jax.Array
    delta: jax.Array
    box_frac: jax.Array


jax.tree_util.register_dataclass(
    SafeState, data_fields=[f.name for f in dataclasses.fields(SafeState)], meta_fields=[]
)


def init_safe(config: bo.BOConfig, safe: SafeSearchConfig, bounds, key, initial_points=None, acq_param=None,
              delta=None, box_frac=None) -> SafeState:
    """`bo.init` for the safe method. With initial_points (k, d), the rest of the initial design
    (n_init - k rows) is drawn uniformly (model coordinates) in the box of side box_frac around
    the first of them, the seed of the safe set (e.g. the default gains); without, it is
    config.design over the whole box (which may be unsafe)."""
    if safe.coordinates == "log":
        coordm.check_log_bounds(bounds, config.dims)
    delta = safe.delta if delta is None else delta
    box_frac = safe.box_frac if box_frac is None else box_frac
    safem.check_delta(delta)
    _check_box_frac(box_frac)
    state = bo.init(config, bounds, key, initial_points, acq_param)
    k = 0 if initial_points is None else int(np.shape(initial_points)[0])
    kd, key = jax.random.split(state.key)
    if 0 < k < config.n_init:
        model = to_model_coordinates(safe, state)
        centre = model.X[0]
        lo, hi = opt.local_boxes(centre[None], model.bounds, box_frac)
        U = designm.uniform(kd, config.n_init - k, jnp.stack([lo[0], hi[0]]))
        state = dataclasses.replace(state, X=state.X.at[k:config.n_init].set(
            from_model_coordinates(safe, U, state.bounds)))
    B = config.budget
    fields = {f.name: getattr(state, f.name) for f in dataclasses.fields(bo.BOState)}
    return SafeState(**{**fields, "key": key}, margin=jnp.zeros((B,), _F64), p_safe=jnp.full((B,), jnp.nan, _F64),
                     delta=jnp.asarray(delta, _F64), box_frac=jnp.asarray(box_frac, _F64))


def next_safe_candidates(config: bo.BOConfig, safe: SafeSearchConfig, state: SafeState):
    """The first half of a safe round (the counterpart of `bo.next_candidates`): split the key and
    `propose_safe` at the state's delta and box_frac. Returns (x (q, d), state with the new key and
    fit, and p_safe filled at the rows the next `tell_safe` stores)."""
    key, sub = jax.random.split(state.key)
    state = dataclasses.replace(state, key=key)
    x, state, step = propose_safe(config, safe, state, state.margin, sub, state.delta, state.box_frac)
    idx = state.count + jnp.arange(config.q)
    return x, dataclasses.replace(state, p_safe=state.p_safe.at[idx].set(step.p_safe, mode="drop"))


def tell_safe(config: bo.BOConfig, safe: SafeSearchConfig, state: SafeState, x, y, failed, margin) -> SafeState:
    """`bo.tell` plus the margins: (k,) of the k observations (NaN/inf stored as safe.nonfinite_margin).
    Failed rows score config.failure_value for the reward GP, which leaves them out; the safety GP
    learns from their margins."""
    buf = store_margin(safe, state, state.margin, margin)
    return dataclasses.replace(bo.tell(config, state, x, y, failed), margin=buf)
