"""gp_jax: Gaussian processes and Bayesian optimisation in JAX.

All GP algebra is float64. Importing gp_jax changes nothing in the process: run GP work inside
`with gp_jax.float64():` (JAX's 64-bit mode for that block; a float32 simulation called from it
keeps its own dtype), or enable `jax_enable_x64` for a whole program. The entry points raise a clear
error when called in 32-bit mode.
"""

import contextlib
import time

import jax

# When this package was imported (mjx_hexa.learning.program_store: source changed later is refused).
IMPORTED_AT = time.time()


@contextlib.contextmanager
def float64(blas_threads: int | None = 1):
    """Context manager: JAX's 64-bit mode for the block (`jax.enable_x64(True)`), which gp_jax needs
    both while tracing and while calling its (jitted) functions; and scipy's BLAS, which jaxlib's
    CPU linear algebra calls, on `blas_threads` threads (None: as it is), restored on exit
    (`linalg.limit_blas_threads`: on a busy 2-core CPU its own thread pool made a vmapped n = 50 LML
    step 83 times slower, docs/bench/blas_threads.json)."""
    with jax.enable_x64(True), linalg.limit_blas_threads(blas_threads):
        yield


# coordinates, safe_search, safe_test_functions, safety: safe BO (issue 13).
from . import coordinates, lbfgs, linalg, safe_search, safe_test_functions, safety, test_functions  # noqa: E402
from .acquisition import (  # noqa: E402
    ACQUISITIONS,
    acquisition_from_moments,
    log_h,
    make_acquisition,
)
from .batch import (  # noqa: E402
    make_distinct,
    pathwise_posterior_samples,
    propose_batch_greedy,
    propose_batch_thompson,
    rff_features,
)
from .bo import (  # noqa: E402
    BOConfig,
    BOState,
    ask,
    best_observation,
    best_so_far,
    init,
    initial_points,
    mean_seen,
    metrics,
    model_mask,
    next_candidates,
    num_failures,
    propose,
    run_bo,
    run_random_search,
    tell,
    worst_seen,
)
from .coordinates import in_log_coordinates, log_from_unit, log_to_unit  # noqa: E402
from .design import initial_design, latin_hypercube, sobol, uniform  # noqa: E402
from .fit import FitInfo, data_finite, fit_gp, lengthscale_log_prior, log_posterior_objective  # noqa: E402
from .gp import (  # noqa: E402
    JITTER_LADDER,
    NOISE_FLOOR,
    DataScaling,
    GPParams,
    Posterior,
    cholesky_with_jitter,
    joint_covariance,
    log_marginal_likelihood,
    masked_gram,
    masked_mean_std,
    mean_and_var,
    observed_rows,
    posterior,
    predict,
    prepare_data,
    sample_joint,
)
from .kernels import (  # noqa: E402
    KERNELS,
    RBF,
    Kernel,
    Matern32,
    Matern52,
    Product,
    Stationary,
    Sum,
    inverse_softplus,
    make_kernel,
    sample_spectral_frequencies,
    softplus,
)
from .optimize import (  # noqa: E402
    evaluate_batch,
    local_boxes,
    optimize_global,
    optimize_local,
    projected_ascent,
)
from .safe_search import (  # noqa: E402
    SafeSearchConfig,
    SafeState,
    SafeStepInfo,
    init_safe,
    maximize_safe,
    next_safe_candidates,
    propose_safe,
    run_safe_bo,
    tell_safe,
)
from .safety import SafetyModel, fit_safety_model, log_probability_safe, probability_safe  # noqa: E402
from .test_functions import TestFunction, ackley, branin, hartmann6, rosenbrock  # noqa: E402
from .validation import FieldError  # noqa: E402
