"""The simulator: the hexarotor-and-wall scene in MJX, the impedance controller, tasks and paths,
one episode as a pure function (`rollout`), its reward and failure checks, and batched evaluation."""

from .allocation import allocate, allocation_matrix
from .controller import impedance_wrench, spring_energy, spring_wrench
from .evaluation import MAX_BATCH, chunk_plan, evaluate, evaluate_in_chunks, validate_gains
from .failure import FAILURE_NAMES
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
from .gradients import (
    finite_difference_gradient,
    reverse_mode_scene,
    reward_and_grad,
    smoothed_gradient,
)
from .model import (
    DIFFERENTIABLE_ITERATIONS,
    FRICTION_PRESETS,
    HexaParams,
    build_mjcf,
    build_model,
    friction_of,
    put_model,
)
from .rewards import FAILURE_REWARD, RewardWeights, episode_reward
from .rollout import PHYSICS, Metrics, RolloutOptions, batch_rollout, rollout
from .scene import ControllerModel, Scene, control_law, make_scene
from .task import EpisodeSpec, Task, broadcast_task, make_task, stack_tasks, validate_task
from .trajectories import (
    CIRCLE,
    DEFAULT_PATHS,
    SQUARE,
    Path,
    circle_path,
    command,
    spec_for,
    square_path,
)

__all__ = [n for n in dir() if not n.startswith("_")]
