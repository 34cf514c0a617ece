"""mjx_hexa: a fully-actuated hexarotor sliding a tool on a wall, simulated in batches with MuJoCo MJX."""

from .allocation import allocate, allocation_matrix
from .controller import impedance_wrench, spring_energy, spring_wrench
from .gains import (
                    DEFAULT_GAINS,
                    EXPERT_GAINS,
                    GAIN_BOUNDS,
                    GAIN_NAMES,
                    NUM_GAINS,
                    SEARCH_SPACES,
                    SearchSpace,
                    search_space,
                    to_physical,
)
from .model import DIFFERENTIABLE_ITERATIONS, FRICTION_PRESETS, HexaParams, build_mjcf, build_model, friction_of, put_model
from .rewards import FAILURE_NAMES, RewardWeights, logistic_conditioning
from .rollout import (
                    ControllerModel,
                    Metrics,
                    RolloutOptions,
                    Scene,
                    batch_rollout,
                    evaluate,
                    make_scene,
                    rollout,
                    validate_gains,
)
from .task import EpisodeSpec, Task, broadcast_task, make_task, spec_for, stack_tasks, validate_task
from .trajectories import CIRCLE, DEFAULT_PATHS, SQUARE, Path, circle_path, command, square_path

__all__ = [n for n in dir() if not n.startswith("_")]

from .gradients import (  # noqa: E402
    finite_difference_gradient,
    reverse_mode_scene,
    reward_and_grad,
    smoothed_gradient,
)

__all__ = [n for n in dir() if not n.startswith("_")]
