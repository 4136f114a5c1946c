"""Tube-based MPC with a nonlinear inner loop for a tilt-rotor UAV carrying a suspended load."""

__version__ = "0.1.0"
__all__ = ["Plant", "PlantParameters", "load_parameters", "load_plant", "__version__"]


def __getattr__(name: str):
    """The plant's names, imported on first use (PEP 562): importing ``tiltrotor`` itself (what
    ``python -m tiltrotor.cli`` does before parsing its arguments) stays cheap, without CasADi
    and SciPy."""
    if name in __all__:
        from . import model

        return getattr(model, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
