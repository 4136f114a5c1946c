"""Vehicles with actuator dynamics for the tests (issue 31): position servos and a rotor lag
on any parameter set."""

from __future__ import annotations


def with_servo(params, response=None, **fields):
    """``params`` with position servos (a first-order 50 ms servo with a 5 ms velocity loop,
    300 deg/s, +-60 deg, an exact encoder and no dead band by default; ``fields`` override)."""
    tilt = {
        "type": "position",
        "response": response or {"type": "first_order", "tau": 0.05, "velocity_tau": 0.005},
        "slew_deg_s": 300.0,
        "angle_min_deg": -60.0,
        "angle_max_deg": 60.0,
        "encoder_resolution_deg": 0.0,
        "deadband_deg": 0.0,
    }
    d = params.to_dict()
    d["actuators"]["tilt"] = tilt | fields
    return type(params).from_dict(d)


def with_lag(params, up=0.03, down=0.05, slew=0.0):
    """``params`` with a rotor lag of ``up`` / ``down`` [s] and a slew limit [N/s] (0: none)."""
    keys = ("actuators.rotor.tau_up", "actuators.rotor.tau_down", "actuators.rotor.slew")
    return params.replace(**dict(zip(keys, (up, down, slew), strict=True)))
