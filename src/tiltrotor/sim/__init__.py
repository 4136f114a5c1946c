"""Simulation: scenarios, references, the closed loop, results and the envelope."""

from .closed_loop import IncompleteRun, LostControl, RunInterrupted, run_closed_loop
from .results import Results
from .scenario import Scenario, load_scenario

__all__ = [
    "run_closed_loop",
    "IncompleteRun",
    "LostControl",
    "RunInterrupted",
    "Results",
    "Scenario",
    "load_scenario",
]
