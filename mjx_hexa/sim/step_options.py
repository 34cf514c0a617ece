"""MuJoCo option settings of the MJX step (disable flags, line-search count, Jacobian layout) that
change the compiled program, applied to a scene without touching its MJCF (issue 14 profiling)."""

from __future__ import annotations

import dataclasses

import mujoco
from mujoco import mjx

from .model import HexaParams, build_model, put_model, to_dtype

# Disable flags that cannot change this scene's physics: it has no equality constraints, joint
# limits, friction loss, springs, dampers or sensors; its only contact is the explicit tip/wall pair
# (parent filtering never applies); the controller already clips ctrl to ctrlrange (clampctrl is
# the identity); the contact time constant 0.02 s exceeds 2 dt = 0.004 s (refsafe never clamps).
PHYSICS_NEUTRAL_FLAGS = ("equality", "frictionloss", "limit", "spring", "damper", "sensor",
                         "filterparent", "clampctrl", "refsafe")
# Flags that do change the solution in principle (warm start of the Newton solver).
PHYSICS_CHANGING_FLAGS = ("warmstart",)
JACOBIANS = {"dense": mujoco.mjtJacobian.mjJAC_DENSE, "sparse": mujoco.mjtJacobian.mjJAC_SPARSE,
             "auto": mujoco.mjtJacobian.mjJAC_AUTO}


@dataclasses.dataclass(frozen=True)
class StepOptions:
    """Options of the MuJoCo model that MJX compiles into the step.

    disable: names of `mujoco.mjtDisableBit` flags, lower case without the `mjDSBL_` prefix
      (e.g. "sensor"); added to the model's own flags.
    ls_iterations: line-search iterations per Newton iteration (None: HexaParams' value).
    jacobian: "dense", "sparse" or "auto" (None: the model's, auto = dense for this nv = 6).
    """

    disable: tuple[str, ...] = ()
    ls_iterations: int | None = None
    jacobian: str | None = None

    def __post_init__(self):
        allowed = sorted(n[len("mjDSBL_"):].lower() for n in dir(mujoco.mjtDisableBit)
                         if n.startswith("mjDSBL_"))
        object.__setattr__(self, "disable", tuple(self.disable))
        for name in self.disable:
            if name not in allowed:
                raise ValueError(f"StepOptions.disable: unknown flag {name!r}; allowed: {allowed}")
        if self.ls_iterations is not None and (isinstance(self.ls_iterations, bool)
                                               or int(self.ls_iterations) < 1):
            raise ValueError(f"StepOptions.ls_iterations: allowed an integer >= 1 or None, "
                             f"got {self.ls_iterations!r}")
        if self.jacobian is not None and self.jacobian not in JACOBIANS:
            raise ValueError(f"StepOptions.jacobian: allowed {sorted(JACOBIANS)} or None, "
                             f"got {self.jacobian!r}")


def apply_step_options(mj_model: mujoco.MjModel, options: StepOptions) -> mujoco.MjModel:
    """A copy of `mj_model` with `options` set (the MJCF equivalent: <flag NAME="disable"/>,
    <option ls_iterations=.. jacobian=..>)."""
    m = mj_model.__copy__()
    for name in options.disable:
        m.opt.disableflags |= int(getattr(mujoco.mjtDisableBit, "mjDSBL_" + name.upper()))
    if options.ls_iterations is not None:
        m.opt.ls_iterations = int(options.ls_iterations)
    if options.jacobian is not None:
        m.opt.jacobian = int(JACOBIANS[options.jacobian])
    return m


def with_step_options(scene, options: StepOptions):
    """`scene` (from `make_scene`) with its MJX model and data template rebuilt under `options`."""
    params: HexaParams = scene.params
    dtype = scene.dtype
    model = put_model(apply_step_options(build_model(params), options), dtype)
    data0 = to_dtype(mjx.make_data(model), dtype)
    return dataclasses.replace(scene, model=model, data0=data0)


__all__ = ["JACOBIANS", "PHYSICS_CHANGING_FLAGS", "PHYSICS_NEUTRAL_FLAGS", "StepOptions",
           "apply_step_options", "with_step_options"]
