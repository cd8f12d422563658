"""The observation builder on hand-built snapshots (no simulator)."""

import math

import numpy as np
import pytest

from intersection_gym.config import IntersectionConfig
from intersection_gym.geometry import IntersectionGeometry
from intersection_gym.observation import FEATURES, ObservationBuilder
from intersection_gym.snapshot import EgoState, Vehicles, WorldSnapshot

GEOMETRY = IntersectionGeometry(arm_length=100.0, lane_width=3.2, junction_half_size=7.2)
NORTH = math.pi / 2


def snapshot(vehicles: list[tuple[float, float, float, float]], ego_y: float = -50.0) -> WorldSnapshot:
    """Ego heading north at (1.6, ego_y), 10 m/s; ``vehicles`` as (x, y, heading, speed)."""
    ego = EgoState(position=np.array([1.6, ego_y]), heading=NORTH, speed=10.0, acceleration=0.5, length=5.0,
                   width=1.8, route="left", route_progress=20.0, route_length=120.0)
    rows = np.array(vehicles, dtype=float).reshape(-1, 4)
    m = len(rows)
    others = Vehicles(ids=[f"v{i}" for i in range(m)], positions=rows[:, :2], headings=rows[:, 2], speeds=rows[:, 3],
                      accelerations=np.zeros(m), lengths=np.full(m, 5.0), widths=np.full(m, 1.8),
                      turn_signals=np.array([1] * m, dtype=np.int8))
    return WorldSnapshot(time=1.0, ego=ego, vehicles=others)


@pytest.fixture
def builder():
    return ObservationBuilder(IntersectionConfig(), GEOMETRY)


def test_ego_row(builder):
    obs = builder.build(snapshot([]))
    assert obs.shape == (8, len(FEATURES)) and obs.dtype == np.float32
    ego = dict(zip(FEATURES, obs[0]))
    assert ego["presence"] == 1 and ego["cos_h"] == 1 and ego["x"] == 0
    # front bumper at y = -47.5, junction box starts at |y| = 7.2 -> 40.3 m ahead
    assert ego["d_junction"] == pytest.approx(40.3 / 100, abs=1e-6)
    assert ego["speed"] == pytest.approx(10.0 / 13.89, abs=1e-6)
    assert ego["turn"] == 1.0 and ego["d_exit"] == pytest.approx(1.0)
    np.testing.assert_array_equal(obs[1:], 0.0)  # padding rows are all zero


def test_vehicle_rows_are_in_the_ego_frame_nearest_first(builder):
    # A vehicle 20 m ahead driving the other way, one 10 m to the ego's left-front going east, one out of range.
    obs = builder.build(snapshot([(-1.6, -30.0, -NORTH, 8.0), (-8.4, -45.0, 0.0, 5.0), (1.6, 90.0, -NORTH, 8.0)]))
    near, ahead = dict(zip(FEATURES, obs[1])), dict(zip(FEATURES, obs[2]))
    assert near["x"] == pytest.approx(0.05) and near["y"] == pytest.approx(0.10)  # forward 5 m, left 10 m
    assert near["sin_h"] == pytest.approx(-1.0)  # heading east = 90 deg clockwise of north
    assert ahead["x"] == pytest.approx(0.2) and ahead["y"] == pytest.approx(0.032)
    assert ahead["vx"] == pytest.approx(-18.0 / (2 * 13.89), abs=1e-6)  # closing at 8 + 10 m/s
    assert ahead["cos_h"] == pytest.approx(-1.0)
    assert ahead["d_junction"] == pytest.approx(-(32.5 - 7.2) / 100, abs=1e-6)  # leaving, front at y=-32.5
    assert obs[3, 0] == 0.0  # the vehicle 140 m away is out of range


def test_rows_are_capped_at_n_minus_one_vehicles(builder):
    vehicles = [(1.6, -50.0 + 8.0 * (i + 1), NORTH, 5.0) for i in range(12)]
    obs = builder.build(snapshot(vehicles))
    assert (obs[:, 0] == 1).all()
    np.testing.assert_allclose(obs[1:, 1], [0.08 * (i + 1) for i in range(7)], atol=1e-6)


def test_values_are_clipped_into_the_box(builder):
    obs = builder.build(snapshot([(1.6, -45.0, NORTH, 500.0)]))
    assert builder.space.contains(obs)
