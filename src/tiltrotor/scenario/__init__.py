"""What a flight asks: the scenario file (trajectory, disturbances, initial state, safety
envelope), the references it builds, wind, and the description of both (``describe``)."""

from .scenario import Scenario, load_scenario

__all__ = ["Scenario", "load_scenario"]
