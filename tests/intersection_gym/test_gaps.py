"""The gap measure (rectangle clearance, the ego's nearest gap) on hand-built snapshots (no simulator)."""

import math

import pytest

from intersection_gym.gaps import nearest_gap, rectangle_clearance
from tests.intersection_gym.test_observation import NORTH, snapshot


@pytest.mark.parametrize(("other", "expected"), [
    ((10.0, 0.0, math.pi, 5.0, 2.0), 5.0),  # behind-to-front
    ((0.0, 3.2, math.pi, 5.0, 2.0), 1.2),  # side by side
    ((2.0, 0.5, 0.3, 5.0, 2.0), 0.0),  # overlapping at an angle
    ((0.0, 10.0, NORTH, 5.0, 2.0), 6.5),  # perpendicular, ahead to the left
    ((0.0, 0.0, NORTH, 5.0, 2.0), 0.0),  # crossing like a plus sign: no corner inside the other
    ((6.0, 3.0, 0.0, 5.0, 2.0), math.hypot(1.0, 1.0)),  # corner to corner
])
def test_rectangle_clearance(other, expected):
    ego = (0.0, 0.0, 0.0, 5.0, 2.0)
    assert rectangle_clearance(ego, other) == pytest.approx(expected)
    assert rectangle_clearance(other, ego) == pytest.approx(expected)


def test_nearest_gap_uses_rectangles_not_centres():
    # An oncoming car in the other lane, level with the ego: 3.2 m between centres, 1.4 m of clearance.
    assert nearest_gap(snapshot([(-1.6, -50.0, -NORTH, 10.0)])) == pytest.approx(1.4)
    assert nearest_gap(snapshot([])) == math.inf
