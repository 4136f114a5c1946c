"""Where a flight starts against its controller's feasible set X_N (issue 34's random recoveries
"from inside X_N"; a campaign's ``feasible_starts``)."""

from __future__ import annotations

from ..interfaces import reference_value
from ..model.layout import PLANAR_ORDERS, REF_PLANAR
from ..scenario.scenario import Scenario
from .closed_loop import initial_state


def starts_in_feasible_set(scenario: Scenario, controller, design) -> bool | None:
    """Whether ``scenario`` starts inside the feasible set X_N of ``controller`` (a cascade
    built on ``design``): its outer loop's QP of the first step, from the error measured at
    the start :func:`~tiltrotor.sim.closed_loop.run_closed_loop` flies from (the design's trim,
    the reference at t = 0, the ``[initial]`` offsets), has a solution. None for a controller
    without such a QP (``lqr``, a user's outer loop)."""
    outer = getattr(getattr(controller, "outer", None), "controller", None)
    feasible_at = getattr(outer, "feasible_at", None)
    if feasible_at is None:
        return None
    reference = scenario.reference(design.config.outer.accel_max)
    x = initial_state(design.trim, reference, scenario)
    ref = reference_value(reference, 0.0)[REF_PLANAR, :PLANAR_ORDERS]
    return feasible_at(x, ref)
