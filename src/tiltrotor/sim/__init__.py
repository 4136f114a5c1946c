"""Simulation: the two closed loops (Python and compiled), their results, criteria and
statuses, the harness for a user's own loop and the plants (our model, MuJoCo)."""

__all__ = [
    "run_closed_loop",
    "IncompleteRun",
    "LostControl",
    "RunInterrupted",
    "Results",
    "Scenario",
    "load_scenario",
]

#: Where each public name lives, imported on first use (PEP 562): a command that only reads a
#: results file (``plot``, ``report``, ``animate``) does not import the loops and the controllers.
_HOMES = {
    "run_closed_loop": "closed_loop",
    "IncompleteRun": "closed_loop",
    "LostControl": "closed_loop",
    "RunInterrupted": "closed_loop",
    "Results": "results",
    "Scenario": "..scenario.scenario",
    "load_scenario": "..scenario.scenario",
}


def __getattr__(name: str):
    if name in _HOMES:
        import importlib

        home = _HOMES[name]
        module = importlib.import_module(home if home.startswith("..") else f".{home}", __name__)
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
