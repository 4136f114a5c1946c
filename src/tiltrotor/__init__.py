"""Tube-based MPC with a nonlinear inner loop for a tilt-rotor UAV carrying a suspended load."""

from .model import Plant, PlantParameters, load_parameters, load_plant

__version__ = "0.1.0"
__all__ = ["Plant", "PlantParameters", "load_parameters", "load_plant", "__version__"]
