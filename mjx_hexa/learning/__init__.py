"""Learning the gains: the objective (candidates -> observations, robust wrapper), the BO driver (a
host loop over one jitted round, lock-step methods, on_round hook, resume by replay or from a checkpoint), the store
of its traced round programs (a warm start), the durable run log and the run folder's lock.

The names below are loaded on first use: `from mjx_hexa.learning import runlock` (the CLI's first
import) does not import MJX."""

from mjx_hexa.lazy import exports

__getattr__, __dir__, __all__ = exports(__name__, dict(
    ascent=("AscentPath",),
    driver=("Checkpoint", "Method", "ReplayMismatch", "Round", "Run", "run", "state_leaves"),
    objective=("GainObjective", "Observation", "Robust", "evaluate_jointly", "observation"),
    program_store=("ProgramStore",),
))
