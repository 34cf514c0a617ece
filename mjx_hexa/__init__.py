"""mjx_hexa: a fully-actuated hexarotor sliding a tool on a wall, simulated in batches with MuJoCo MJX,
and the Bayesian optimisation that learns its impedance gains.

Layers (arrows point one way): `app` (CLI, config, render, plots) -> `learning` (objective, driver,
run log) -> `sim` (the simulator) and `gp_jax`. The package's own names are the simulator's public
API (`mjx_hexa.sim`), loaded on first use so that `python -m mjx_hexa` can import MJX its own way.
"""

import importlib
import time

# When this package was imported: a source file changed after it may not be the code this process
# runs (mjx_hexa.learning.program_store refuses to key programs on such files).
IMPORTED_AT = time.time()


def __getattr__(name):
    sim = importlib.import_module("mjx_hexa.sim")
    try:
        return getattr(sim, name)
    except AttributeError:
        raise AttributeError(f"module 'mjx_hexa' has no attribute {name!r}") from None


def __dir__():
    return sorted(set(globals()) | set(importlib.import_module("mjx_hexa.sim").__all__))
