"""mjx_hexa: a fully-actuated hexarotor sliding a tool on a wall, simulated in batches with MuJoCo MJX."""

# mujoco reads MUJOCO_GL when it is imported and raises on a value it does not know. That error is
# kept for the first use of a name below instead of failing `import mjx_hexa`, so that the
# `mjx-hexa` command line (which imports this package first) can report it in one line.
try:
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

    from .gradients import (
        finite_difference_gradient,
        reverse_mode_scene,
        reward_and_grad,
        smoothed_gradient,
    )
except RuntimeError as _err:
    if "MUJOCO_GL" not in str(_err):
        raise
    _MUJOCO_ERROR = f"mjx_hexa cannot import mujoco: {_err}"

    def __getattr__(name):
        import os

        here = os.path.dirname(__file__)
        if name.startswith("__") or os.path.exists(os.path.join(here, name + ".py")) \
                or os.path.isdir(os.path.join(here, name)):
            raise AttributeError(name)  # a submodule: `from mjx_hexa import cli` imports it
        raise ImportError(_MUJOCO_ERROR)

__all__ = [n for n in dir() if not n.startswith("_")]
