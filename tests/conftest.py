"""Project-wide test setup: CPU backend, x64 on (gp_jax needs it; mjx_hexa runs float32 inside)."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
