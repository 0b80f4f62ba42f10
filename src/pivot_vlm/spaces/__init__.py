"""Action spaces: what can be chosen, and where each choice is drawn."""

from pivot_vlm.spaces.arrow2d import Arrow2D
from pivot_vlm.spaces.base import (
    ActionSpace,
    MarkCenters,
    PixelSpace,
    as_actions,
    distance,
    extent,
)
from pivot_vlm.spaces.end_effector import EndEffector3D
from pivot_vlm.spaces.image_point import ImagePoint
from pivot_vlm.spaces.navigation import Navigation
from pivot_vlm.spaces.trajectory import Trajectory

__all__ = [
    "ActionSpace",
    "Arrow2D",
    "EndEffector3D",
    "ImagePoint",
    "MarkCenters",
    "Navigation",
    "PixelSpace",
    "Trajectory",
    "as_actions",
    "distance",
    "extent",
]
