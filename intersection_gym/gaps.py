"""Gaps between vehicles: the clearance between two vehicles' rectangles and the ego's nearest gap.

:func:`nearest_gap` is the gap the env reports and scores: ``info["nearest_gap"]``, the reward's ``R_distance``
(Eq. 14), the episode summary's ``min_gap`` / ``mean_gap`` and the evaluation's per-decision gaps all come from it,
and the real-data converters compute it on their snapshots the same way. The observation does not use it (its rows
are centre positions).
"""

from __future__ import annotations

import math

from intersection_gym.snapshot import WorldSnapshot


def _corners_in_frame(dx: float, dy: float, rel_heading: float, half_length: float, half_width: float):
    """Corners of a rectangle centred at (dx, dy) with heading ``rel_heading``, in another box's frame."""
    c, s = math.cos(rel_heading), math.sin(rel_heading)
    return [(dx + c * f - s * side, dy + s * f + c * side)
            for f, side in ((half_length, half_width), (-half_length, half_width), (-half_length, -half_width),
                         (half_length, -half_width))]


def _against_box(corners, box_half_length: float, box_half_width: float) -> tuple[bool, float]:
    """Whether the box's own axes separate ``corners`` from the box, and their smallest distance to it."""
    xs, ys = [x for x, _ in corners], [y for _, y in corners]
    separated = (min(xs) > box_half_length or max(xs) < -box_half_length or min(ys) > box_half_width
                 or max(ys) < -box_half_width)
    distance = min(math.hypot(max(abs(x) - box_half_length, 0.0), max(abs(y) - box_half_width, 0.0))
                   for x, y in corners)
    return separated, distance


def rectangle_clearance(a: tuple[float, float, float, float, float], b: tuple[float, float, float, float, float]):
    """Euclidean clearance (m) between two rectangles ``(x, y, heading, length, width)``; 0 if they overlap.

    Two disjoint convex polygons are nearest at a vertex of one of them, so the clearance is the smallest distance
    from a corner of either rectangle to the other (a point-to-box distance in that box's own frame). Overlap is the
    separating-axis test, whose axes are the two boxes' own frames. Plain floats: for the one or two candidates
    per step this is several times faster than numpy.
    """
    ax, ay, ah, al, aw = a
    bx, by, bh, bl, bw = b
    dx, dy = bx - ax, by - ay
    ca, sa, cb, sb = math.cos(ah), math.sin(ah), math.cos(bh), math.sin(bh)
    sep_a, to_a = _against_box(_corners_in_frame(dx * ca + dy * sa, dy * ca - dx * sa, bh - ah, bl / 2, bw / 2),
                               al / 2, aw / 2)
    sep_b, to_b = _against_box(_corners_in_frame(-dx * cb - dy * sb, dx * sb - dy * cb, ah - bh, al / 2, aw / 2),
                               bl / 2, bw / 2)
    return min(to_a, to_b) if (sep_a or sep_b) else 0.0


def nearest_gap(snapshot: WorldSnapshot) -> float:
    """Clearance (m) between the ego's rectangle and the nearest vehicle's; ``inf`` on an empty road."""
    vehicles, ego = snapshot.vehicles, snapshot.ego
    if len(vehicles) == 0:
        return float("inf")
    # Clearance lies in [centre distance - both half diagonals, centre distance]: only vehicles whose lower bound
    # beats the best upper bound can be nearest, usually one or two, so the exact test runs on those alone.
    # Plain floats: faster than numpy for the handful of vehicles around a junction.
    ex, ey = float(ego.position[0]), float(ego.position[1])
    positions, headings = vehicles.positions.tolist(), vehicles.headings.tolist()
    lengths, widths = vehicles.lengths.tolist(), vehicles.widths.tolist()
    distances = [math.sqrt((x - ex) * (x - ex) + (y - ey) * (y - ey)) for x, y in positions]
    ego_radius = 0.5 * math.hypot(ego.length, ego.width)
    best_upper = min(distances)
    ego_box = (ex, ey, ego.heading, ego.length, ego.width)
    return min(rectangle_clearance(ego_box, (*positions[i], headings[i], lengths[i], widths[i]))
               for i, d in enumerate(distances)
               if d - (0.5 * math.hypot(lengths[i], widths[i]) + ego_radius) <= best_upper)
