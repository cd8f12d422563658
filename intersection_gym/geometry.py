"""Intersection geometry shared by the backends, the observation and the renderer.

A four-arm cross, junction centre at the origin, arms along the axes, one lane each way, right-hand traffic.
The ego always enters from the ``south`` arm; its route names where it leaves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ARM_DIRECTIONS = {"north": (0.0, 1.0), "east": (1.0, 0.0), "south": (0.0, -1.0), "west": (-1.0, 0.0)}
EGO_ENTRY_ARM = "south"
EGO_EXIT_ARM = {"left": "west", "straight": "north", "right": "east"}
ROUTE_CODE = {"right": -1.0, "straight": 0.0, "left": 1.0}


@dataclass(frozen=True)
class IntersectionGeometry:
    """Dimensions of one backend's intersection.

    :param arm_length: metres from the junction centre to the end of each arm.
    :param lane_width: metres; lanes are centred ``lane_width / 2`` right of each arm's axis.
    :param junction_half_size: half the side of the square junction box (metres from the centre to where an
        arm meets the junction).
    """

    arm_length: float
    lane_width: float
    junction_half_size: float

    def distance_to_junction(self, front_positions: np.ndarray, headings: np.ndarray) -> np.ndarray:
        """Signed distance (m) from each vehicle's front to the junction box along its arm.

        Positive while approaching, 0 inside the box, negative after leaving it (distance driven away).
        Uses the Chebyshev norm, exact for arm-aligned vehicles on this square layout.
        """
        front_positions = np.asarray(front_positions, dtype=np.float64).reshape(-1, 2)
        outside = np.maximum(np.abs(front_positions).max(axis=1) - self.junction_half_size, 0.0)
        heading_vec = np.stack([np.cos(headings), np.sin(headings)], axis=-1).reshape(-1, 2)
        approaching = np.einsum("ij,ij->i", heading_vec, -front_positions) > 0.0
        return np.where(approaching, outside, -outside)
