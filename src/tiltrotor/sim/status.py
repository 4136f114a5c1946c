"""How a run ended, shared by both closed loops, the CLI and campaigns."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

__all__ = ["RunStatus", "FlightRecord"]


class RunStatus(enum.StrEnum):
    """The status of a run (``results.meta["status"]``; equal to its string value)."""

    COMPLETED = "completed"
    DIVERGED = "diverged"  # left the safety envelope, a non-finite state or a controller fault
    INTERRUPTED = "interrupted"  # Ctrl-C or SIGTERM
    TIMEOUT = "timeout"  # the wall-clock budget ran out
    # a plug-in (reference, disturbance, controller) returned what its protocol forbids
    PLUGIN_FAULT = "plugin_fault"


@dataclass
class FlightRecord:
    """What either loop (:func:`~tiltrotor.sim.closed_loop.fly_python`,
    :func:`~tiltrotor.sim.compiled_loop.fly_compiled`) returns: the setup's logs filled for
    ``n_done`` inner steps, and how the flight ended.

    Attributes
    ----------
    status : RunStatus
    message : str
        One line ("" when completed).
    n_done : int
        Inner steps flown.
    u_last : ndarray (4,)
        The input applied last (held at the end of the logs).
    counters : dict
        The controller's event counters plus ``plant_saturated_steps``.
    wall : float
        Wall time of the loop [s].
    loop : str
        ``"python"`` or ``"compiled"``.
    logging_seconds : float
        Wall time the Python loop spent logging [s] (0 for the compiled loop).
    """

    status: RunStatus
    message: str
    n_done: int
    u_last: np.ndarray
    counters: dict = field(default_factory=dict)
    wall: float = 0.0
    loop: str = "python"
    logging_seconds: float = 0.0
