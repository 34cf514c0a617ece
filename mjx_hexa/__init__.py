"""mjx_hexa: a fully-actuated hexarotor sliding a tool on a wall, simulated in batches with MuJoCo MJX,
and the Bayesian optimisation that learns its impedance gains.

Layers (arrows point one way): `app` (CLI, config, render, plots) -> `learning` (objective, driver,
run log) -> `sim` (the simulator) and `gp_jax`. The names below are the simulator's public API.
"""

from .sim import *  # noqa: F403
from .sim import __all__  # noqa: F401
