"""Plant model: parameters, kinematics, Euler-Lagrange dynamics, hover trim and simulation."""

from .dynamics import symbolic_model
from .layout import D_NAMES, NQ, NU, NX, Q_NAMES, Q_UNITS, U_NAMES, U_UNITS
from .params import ParameterError, PlantParameters, load_parameters
from .plant import TRIM_KEYS, Plant, Trim, TrimError, load_plant
from .simulate import PlantSimulator, SimulationError

__all__ = [
    "D_NAMES",
    "NQ",
    "NU",
    "NX",
    "Q_NAMES",
    "Q_UNITS",
    "U_NAMES",
    "U_UNITS",
    "symbolic_model",
    "ParameterError",
    "PlantParameters",
    "load_parameters",
    "TRIM_KEYS",
    "Plant",
    "Trim",
    "TrimError",
    "load_plant",
    "PlantSimulator",
    "SimulationError",
]
