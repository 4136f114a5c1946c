"""Simulation: the two closed loops (Python and compiled), their results, criteria and
statuses, the harness for a user's own loop and the plants (our model, MuJoCo)."""

from ..scenario.scenario import Scenario, load_scenario
from .closed_loop import IncompleteRun, LostControl, RunInterrupted, run_closed_loop
from .results import Results

__all__ = [
    "run_closed_loop",
    "IncompleteRun",
    "LostControl",
    "RunInterrupted",
    "Results",
    "Scenario",
    "load_scenario",
]
