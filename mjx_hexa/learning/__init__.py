"""Learning the gains: the objective (candidates -> observations, robust wrapper), the BO driver (a
host loop over one jitted round, lock-step methods, on_round hook, resume by replay) and the durable
run log."""

from .driver import Method, ReplayMismatch, Round, Run, run
from .objective import GainObjective, Observation, Robust, evaluate_jointly, observation
