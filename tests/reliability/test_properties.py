"""Property-based tests (hypothesis): the config validation, the observation builder and the real-data converters
never crash or produce garbage, whatever they are fed.

* config: any nested mapping is either a valid config, which round-trips through ``to_dict`` / ``from_dict`` and
  JSON, or a ``ConfigError``;
* observation: any snapshot gives an ``(N, F)`` float32 observation, finite and within [-1, 1], or a ``ValueError``
  naming a non-finite input; a non-finite ego state or vehicle position always raises (never silently dropped);
* converters: any small track file is either converted to valid episodes (observations finite and in the space,
  actions in range, rewards finite) or refused with ``TrajectoryFormatError`` (or the documented ``ValueError``
  that no track crosses the junction).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

from intersection_gym.config import SECTIONS, ConfigError, IntersectionConfig
from intersection_gym.geometry import IntersectionGeometry
from intersection_gym.observation import FEATURES, ObservationBuilder
from intersection_gym.snapshot import EgoState, Vehicles, WorldSnapshot

SETTINGS = settings(max_examples=150, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

# -- config ---------------------------------------------------------------------------------------------------
FIELDS = {name: [f.name for f in dataclasses.fields(cls)] for name, cls in SECTIONS.items()}
ALL_FIELDS = sorted({f for fields in FIELDS.values() for f in fields})
scalars = st.one_of(
    st.none(), st.booleans(), st.integers(), st.integers(-5, 100), st.sampled_from([2**63, 2**1024, -(10**400)]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-10, 200), st.text(max_size=8),
    st.sampled_from(["priority", "right_before_left", "allway_stop", "unregulated", "left", "straight", "right",
                     "random", "agent", "sumo", "default", "with_hard_brake", "auto", "in_process", "subprocess",
                     "highway", "north", "east", "south", "west"]))
values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=3),
    st.dictionaries(st.one_of(st.sampled_from(["left", "straight", "right", "north", "east", "south", "west"]),
                              st.text(max_size=5)), inner, max_size=4)), max_leaves=8)
sections = st.sampled_from(sorted(SECTIONS)).flatmap(
    lambda name: st.tuples(st.just(name), st.one_of(
        st.dictionaries(st.sampled_from(FIELDS[name]), values, max_size=4),
        values)))
overrides = st.one_of(
    st.dictionaries(st.one_of(st.sampled_from(ALL_FIELDS), st.text(max_size=6)), values, max_size=4),
    st.lists(sections, max_size=4).map(dict),
    values)


@SETTINGS
@given(overrides)
@example({"step_length": {}})  # was a TypeError: a mapping passed the check of a float field
@example({"vehicles": 10**400})  # was an OverflowError: math.isfinite of a huge int
@example({"time_limit": 10**400})
@example({"traffic": {"vehicles_per_hour": {"north": 10**400}}})
@example({"time_limit": 3600})  # valid: the largest time limit
def test_config_is_valid_or_a_config_error(candidate):
    try:
        config = IntersectionConfig.from_dict(candidate)
    except ConfigError:
        return
    plain = config.to_dict()
    assert IntersectionConfig.from_dict(plain) == config
    assert IntersectionConfig.from_dict(json.loads(json.dumps(plain, allow_nan=False))) == config
    assert config.updated({}) == config


# -- observation ----------------------------------------------------------------------------------------------
special = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0, -0.0, 5e-324])
plain_float = st.floats(-150, 150, allow_nan=False)
number = st.one_of(plain_float, plain_float, plain_float, special, st.floats(allow_nan=True, allow_infinity=True))


@st.composite
def snapshots(draw):
    m = draw(st.one_of(st.just(0), st.integers(0, 6), st.integers(0, 80)))

    def column(shape=()):
        return np.array(draw(st.lists(number, min_size=int(np.prod((m, *shape))), max_size=int(np.prod((m, *shape))))),
                        dtype=np.float64).reshape((m, *shape))

    ego = EgoState(position=np.array([draw(number), draw(number)]), heading=draw(number), speed=draw(number),
                   acceleration=draw(number), length=draw(number), width=draw(number),
                   route=draw(st.sampled_from(["left", "straight", "right"])), route_progress=draw(number),
                   route_length=draw(number))
    vehicles = Vehicles(ids=[f"v{i}" for i in range(m)], positions=column((2,)), headings=column(), speeds=column(),
                        accelerations=column(), lengths=column(), widths=column(),
                        turn_signals=np.array(draw(st.lists(st.sampled_from([-1, 0, 1]), min_size=m, max_size=m)),
                                              dtype=np.int8))
    return WorldSnapshot(time=0.0, ego=ego, vehicles=vehicles)


BUILDERS = {n: ObservationBuilder(IntersectionConfig.from_dict({"observation": {"vehicles": n, "range": r}}),
                                  IntersectionGeometry(arm_length=100.0, lane_width=3.2, junction_half_size=7.0))
            for n, r in ((2, 1.0), (8, 100.0), (16, 1e6))}


@SETTINGS
@given(snapshots(), st.sampled_from(sorted(BUILDERS)))
def test_observation_is_finite_in_the_box_or_a_value_error(snapshot, rows):
    builder = BUILDERS[rows]
    ego = snapshot.ego
    ego_values = [*ego.position, ego.heading, ego.speed, ego.acceleration, ego.length, ego.route_progress,
                  ego.route_length]
    must_raise = not (np.isfinite(ego_values).all() and np.isfinite(snapshot.vehicles.positions).all())
    try:
        obs = builder.build(snapshot)
    except ValueError as error:
        assert re.search(r"snapshot\.(ego|vehicles)\.\w+.* is not finite", str(error)), error
        event("ValueError")
        return
    event("observation")
    assert not must_raise, "a non-finite ego state or vehicle position was accepted silently"
    assert obs.shape == (rows, len(FEATURES)) and obs.dtype == np.float32
    assert np.isfinite(obs).all() and obs.min() >= -1.0 and obs.max() <= 1.0
    assert builder.space.contains(obs)


@SETTINGS
@given(snapshots(), st.sampled_from(sorted(BUILDERS)))
def test_finite_snapshots_always_give_an_observation(snapshot, rows):
    """However large, finite numbers are accepted (no ValueError, no NaN from inf - inf)."""
    for array in (snapshot.vehicles.positions, snapshot.vehicles.headings, snapshot.vehicles.speeds,
                  snapshot.vehicles.accelerations, snapshot.vehicles.lengths, snapshot.vehicles.widths,
                  snapshot.ego.position):
        array[~np.isfinite(array)] = 1e300
    ego = snapshot.ego
    for name in ("heading", "speed", "acceleration", "length", "width", "route_progress", "route_length"):
        if not math.isfinite(getattr(ego, name)):
            setattr(ego, name, -1e300)
    obs = BUILDERS[rows].build(snapshot)
    assert np.isfinite(obs).all() and BUILDERS[rows].space.contains(obs)


# -- real-data converters -------------------------------------------------------------------------------------
def _documented(error: ValueError) -> bool:
    from intersection_gym.data.trajectories import TrajectoryFormatError

    return isinstance(error, TrajectoryFormatError) or bool(re.search(r"track .* crosses the junction", str(error)))


def _check_episodes(episodes, config) -> None:
    n = config.observation.vehicles
    for episode in episodes:
        t = len(episode.actions)
        assert t >= 2 and episode.observations.shape == (t + 1, n, len(FEATURES))
        assert episode.observations.dtype == np.float32 and np.isfinite(episode.observations).all()
        assert np.abs(episode.observations).max() <= 1.0
        assert episode.actions.min() >= 0 and episode.actions.max() < 3
        assert np.isfinite(episode.rewards).all()


bad_value = st.sampled_from(["nan", "inf", "-inf", "1e308", "", "x"])


@st.composite
def track_rows(draw):
    """Rows ``(track, frame, x, y, heading, speed)`` of 0-4 tracks in the junction frame (centre at the origin):
    straight or turning crossings, parked cars and random points, with optional damage: a bad value, shuffled or
    repeated frames, a huge coordinate, a track of one row."""
    rows = []
    for track in range(draw(st.integers(0, 3))):
        kind = draw(st.sampled_from(["crossing"] * 4 + ["turning"] * 3 + ["parked", "random"]))
        n = draw(st.one_of(st.integers(1, 5), st.integers(110, 180)))
        first = draw(st.integers(0, 30))
        speed = draw(st.floats(0.0, 20.0) if kind == "random" else st.floats(7.0, 15.0))
        angle = draw(st.sampled_from([0.0, math.pi / 2, math.pi, -math.pi / 2])) + draw(st.floats(-0.2, 0.2))
        for k in range(n):
            if kind == "random":
                x, y, h = draw(st.floats(-200, 200)), draw(st.floats(-200, 200)), draw(st.floats(-3, 3))
            elif kind == "parked":
                x, y, h = 30.0, -4.0, angle
            else:
                s = -60.0 + speed * 0.1 * k
                h = angle + (0.0 if kind == "crossing" or s < 0 else min(s / 10.0, 1.0) * math.pi / 2)
                x, y = s * math.cos(angle) + 1.75 * math.sin(angle), s * math.sin(angle) - 1.75 * math.cos(angle)
            rows.append([str(track + 1), first + k, x, y, math.atan2(math.sin(h), math.cos(h)),
                         0.0 if kind == "parked" else speed])
    damage = draw(st.sampled_from(["none"] * 4 + ["value", "shuffle", "repeat", "huge"]))
    if rows and damage == "value":
        row, column = draw(st.integers(0, len(rows) - 1)), draw(st.integers(1, 5))
        rows[row][column] = draw(bad_value)
    elif rows and damage == "shuffle":
        order = draw(st.permutations(range(len(rows))))
        rows = [rows[i] for i in order]
    elif rows and damage == "repeat":
        rows.insert(draw(st.integers(0, len(rows))), list(rows[draw(st.integers(0, len(rows) - 1))]))
    elif rows and damage == "huge":
        rows[draw(st.integers(0, len(rows) - 1))][2] = 1e300
    return rows


def _write_interaction(path, rows) -> None:
    from intersection_gym.data import interaction

    lines = [",".join(interaction.VEHICLE_COLUMNS)]
    for track, frame, x, y, h, v in rows:
        try:
            vx, vy = float(v) * math.cos(float(h)), float(v) * math.sin(float(h))
        except ValueError:
            vx = vy = v
        frame_text = str(frame)
        stamp = str(100 * frame) if isinstance(frame, int) else frame
        lines.append(f"{track},{frame_text},{stamp},car,{x},{y},{vx},{vy},{h},4.5,1.8")
    path.write_text("\n".join(lines) + "\n")


FT = 0.3048


def _write_ngsim(path, rows) -> None:
    from intersection_gym.data import ngsim

    lines = [",".join(ngsim.COLUMNS)]
    for track, frame, x, y, h, v in rows:
        def feet(value, offset=0.0):
            try:
                return repr(float(value) / FT + offset)
            except ValueError:
                return value

        try:
            fx, fy = float(x) + 2.25 * math.cos(float(h)), float(y) + 2.25 * math.sin(float(h))  # front centre
        except ValueError:
            fx, fy = x, y
        stamp = 1_113_433_135_300 + 100 * frame if isinstance(frame, int) else frame
        near = 1 if isinstance(x, float) and isinstance(y, float) and max(abs(x), abs(y)) < 30 else 0
        lines.append(",".join(str(c) for c in [
            track, frame, 100, stamp, feet(fx), feet(fy), feet(fx, 6e6), feet(fy, 1.8e6), 14.8, 5.9, 2, feet(v), 0,
            1, 101, 201, near, 0, 2, 1, 0, 0, 0, 0, "lankershim"]))
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("source", ["interaction", "ngsim"])
@settings(max_examples=60, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(rows=track_rows())
def test_converters_give_valid_episodes_or_their_documented_error(source, rows, tmp_path):
    from intersection_gym.data import interaction, ngsim

    config = IntersectionConfig()
    path = tmp_path / ("vehicle_tracks_000.csv" if source == "interaction" else "trajectories.csv")
    if source == "interaction":
        _write_interaction(path, rows)
        convert = lambda: interaction.convert(path, "DR_USA_Intersection_TEST", junction_centre=(0.0, 0.0),  # noqa: E731
                                              junction_half_size=8.0, pedestrians=False)
    else:
        _write_ngsim(path, rows)
        convert = lambda: ngsim.convert(path, junction_centre=(0.0, 0.0), junction_half_size=8.0)  # noqa: E731
    try:
        result = convert()
    except ValueError as error:
        assert _documented(error), f"{type(error).__name__}: {error}"
        event(f"refused: {str(error).split(': ', 1)[-1][:40]}")
        return
    event("converted")
    assert result.episodes
    _check_episodes(result.episodes, config)
