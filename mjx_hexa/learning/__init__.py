"""Learning the gains: the objective (candidates -> observations, robust wrapper), the BO driver (a
host loop over one jitted round, lock-step methods, on_round hook, resume by replay), the durable
run log and the run folder's lock.

The names below are loaded on first use: `from mjx_hexa.learning import runlock` (the CLI's first
import) does not import MJX."""

import importlib

_NAMES = dict(
    driver=("Method", "ReplayMismatch", "Round", "Run", "run"),
    objective=("GainObjective", "Observation", "Robust", "evaluate_jointly", "observation"),
)
_WHERE = {name: module for module, names in _NAMES.items() for name in names}
__all__ = sorted(_WHERE)


def __getattr__(name):
    if name in _WHERE:
        return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
