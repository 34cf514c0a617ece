"""Write the API reference (Markdown) from the docstrings: `python docs/gen_api.py > docs/api.md`."""

import importlib
import inspect
import re
import os
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

MODULES = [
    ("mjx_hexa", None),  # the package's re-exported names (the simulator, mjx_hexa.sim)
    ("mjx_hexa.sim.evaluation", ["chunk_plan", "evaluate_in_chunks"]),
    ("mjx_hexa.sim.rewards", ["episode_reward", "RewardWeights"]),
    ("mjx_hexa.sim.failure", ["failure_reason"]),
    ("mjx_hexa.sim.reference", ["c_mujoco_episode", "circle_tracking_error_estimate_m"]),
    ("mjx_hexa.sim.placement", ["Placement", "evaluate_placed"]),
    ("mjx_hexa.learning.objective", ["GainObjective", "Robust", "Observation", "evaluate_jointly",
                                     "observation"]),
    ("mjx_hexa.learning.ascent", ["ascent", "start_design", "AscentPath", "check"]),
    ("mjx_hexa.learning.driver", ["run", "Method", "Round", "Run", "ReplayMismatch"]),
    ("mjx_hexa.learning.program_store", ["ProgramStore", "Unstorable"]),
    ("mjx_hexa.learning.runlog", ["create", "read", "repair_truncated_tail", "repair_duplicates", "RunLog",
                                  "RoundLog", "CorruptLogError", "TruncatedLogError",
                                  "DuplicateEvaluationsError"]),
    ("mjx_hexa.learning.runlock", ["acquire", "RunLockedError"]),
    ("mjx_hexa.learning.evolution", ["run", "CMAESConfig", "ESRound", "ESRun"]),
    ("mjx_hexa.app.learn", ["learn", "LearnResult", "history", "read_history", "build_task", "build_spec",
                            "build_space", "build_bo_config", "build_objective", "airframe_record"]),
    ("mjx_hexa.app.config", ["load", "validate", "parse_override", "to_toml", "diff", "ConfigError"]),
    ("mjx_hexa.app.render", ["record_episode", "render_frames", "write_outputs", "is_blank"]),
    ("mjx_hexa.app.progress", ["enabled", "bar"]),
    ("mjx_hexa.app", None),  # run reports and the gains export
    ("mjx_hexa.app.best_trace", ["record_best_trace"]),
    ("gp_jax", ["float64", "BOConfig", "BOState", "init", "ask", "propose", "next_candidates", "tell",
                "run_bo", "run_random_search", "best_observation", "best_so_far", "metrics",
                "model_mask", "FieldError"]),
    ("gp_jax.bo", ["settings", "check_settings", "check_type", "setting"]),
    ("gp_jax.fit", ["fit_gp", "FitInfo"]),
    ("gp_jax.safety", ["fit_safety_model", "probability_safe", "SafetyModel"]),
    ("gp_jax.safe_search", ["SafeSearchConfig", "propose_safe", "run_safe_bo"]),
    ("gp_jax.coordinates", ["log_to_unit", "log_from_unit", "in_log_coordinates"]),
]


def _sig(obj):
    try:
        # without the memory addresses of function defaults, so that the page is reproducible
        return re.sub(r" at 0x[0-9a-f]+>", ">", str(inspect.signature(obj)))
    except (TypeError, ValueError):
        return ""


def main():
    from mjx_hexa.app.cli import import_mjx_quietly

    import_mjx_quietly()
    print("# API reference\n")
    print("Generated from the docstrings by `docs/gen_api.py` (`make api-docs`); do not edit by hand.\n")
    for modname, names in MODULES:
        mod = importlib.import_module(modname)
        print(f"## `{modname}`\n")
        doc = inspect.getdoc(mod)
        if doc:
            print(doc + "\n")
        if names is None:
            names = sorted(n for n in getattr(mod, "__all__", dir(mod))
                           if not n.startswith("_") and (inspect.isfunction(getattr(mod, n))
                                                         or inspect.isclass(getattr(mod, n))))
        for n in names:
            obj = getattr(mod, n)
            kind = "class" if inspect.isclass(obj) else "def"
            print(f"### `{kind} {n}{_sig(obj)}`\n")
            d = inspect.getdoc(obj)
            print((d or "(no docstring)") + "\n")


if __name__ == "__main__":
    main()
