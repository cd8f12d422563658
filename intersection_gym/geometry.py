"""Intersection geometry shared by the backends, the observation and the renderer.

A four-arm cross, junction centre at the origin, arms along the axes, one lane each way, right-hand traffic.
The ego always enters from the ``south`` arm; its route names where it leaves.
"""

from __future__ import annotations

from dataclasses import dataclass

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

    def distance_to_junction(self, front_x: float, front_y: float, cos_heading: float, sin_heading: float) -> float:
        """Signed distance (m) from a vehicle's front to the junction box along its arm.

        Positive while approaching (heading towards the centre), 0 inside the box, negative after leaving it
        (distance driven away). Uses the Chebyshev norm, exact for arm-aligned vehicles on this square layout.
        Plain floats: the observation calls it once per row and decision.
        """
        outside = max(max(abs(front_x), abs(front_y)) - self.junction_half_size, 0.0)
        approaching = cos_heading * -front_x + sin_heading * -front_y > 0.0
        return outside if approaching else -outside
