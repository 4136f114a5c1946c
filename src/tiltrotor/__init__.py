"""Tube-based MPC with nonlinear inner loop for a tilt-rotor UAV carrying a suspended load."""

__version__ = "0.1.0"
