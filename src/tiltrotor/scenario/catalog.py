"""Every built-in trajectory type by its ``[trajectory] type``, and the reference of a table."""

from __future__ import annotations

from .csv_path import csv_reference
from .references import HoverReference, SquareReference, circle_reference, lemniscate_reference
from .waypoints import waypoints_reference

#: Trajectory type -> the builder of its reference from the validated table.
REFERENCES = {
    "square": SquareReference,
    "hover": HoverReference,
    "circle": circle_reference,
    "helix": circle_reference,
    "lemniscate": lemniscate_reference,
    "waypoints": waypoints_reference,
    "csv": csv_reference,
}


def make_reference(cfg):
    """The reference object of a scenario's ``[trajectory]`` table (by its ``type``)."""
    return REFERENCES[cfg.type](cfg)
