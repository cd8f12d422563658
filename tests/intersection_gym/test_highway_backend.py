"""The highway-env backend: same contract as the SUMO backend, and stock highway-env left as it was."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from highway_env.road.lane import AbstractLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle, LinearVehicle
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle
from highway_env.vehicle.kinematics import Vehicle
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from intersection_gym.actions import ACCELERATE, DECELERATE, KEEP
from intersection_gym.backends import highway_backend
from intersection_gym.backends.highway_backend import HighwayBackend, IntersectionNetwork, IntersectionRoad
from intersection_gym.config import ARMS as HIGHWAY_ARMS
from intersection_gym.config import ROUTES, ConfigError, IntersectionConfig
from intersection_gym.geometry import ARM_DIRECTIONS, ROUTE_CODE, exit_arm
from tests.conftest import assert_same_episode, outcome_rates, run_episode, run_scripted

ENV_ID = "UnsignalisedIntersection-v0"
BACKENDS = ("sumo", "highway")
# highway-env's classes whose class attributes its envs (or a careless backend) could change process-wide.
HIGHWAY_CLASSES = (Vehicle, ControlledVehicle, MDPVehicle, IDMVehicle, LinearVehicle, Road, RegulatedRoad, RoadNetwork,
                   AbstractLane)


def _class_state() -> dict:
    return {cls: dict(vars(cls)) for cls in HIGHWAY_CLASSES}


@pytest.fixture(scope="module", autouse=True)
def restore_highway_classes():
    """Stock ``intersection-v0`` (run below) rewrites IDMVehicle's attributes: leave the process as we found it."""
    saved = {cls: {k: v for k, v in vars(cls).items() if k.isupper()} for cls in HIGHWAY_CLASSES}
    yield
    for cls, attributes in saved.items():
        for name, value in attributes.items():
            setattr(cls, name, value)


# -- the Gymnasium / SB3 contract ---------------------------------------------------------------------------------
@pytest.mark.parametrize("overrides", [{}, {"ego_route": "left"}, {"ego_route": "straight"}, {"ego_route": "right"},
                                       {"history_length": 4}, {"ego": {"control": "simulator"}}],
                         ids=["default", "left", "straight", "right", "history", "idm_driver"])
def test_checkers_pass(overrides):
    render_mode = "rgb_array" if not overrides else None
    env = gym.make(ENV_ID, backend="highway", render_mode=render_mode, **overrides)
    try:
        gym_check_env(env.unwrapped, skip_render_check=render_mode is None)
        sb3_check_env(env.unwrapped, warn=True)
    finally:
        env.close()


def test_same_seed_same_episode_across_runs_and_instances():
    runs = []
    for _ in range(2):
        env = gym.make(ENV_ID, backend="highway", traffic={"vehicles_per_hour": 400})
        try:
            runs.append([run_scripted(env, 3), run_scripted(env, 4), run_scripted(env, 3)])
        finally:
            env.close()
    (first, other, again), (first_b, other_b, _) = runs
    assert_same_episode(first, again)
    assert_same_episode(first, first_b)
    assert_same_episode(other, other_b)
    assert len(first) != len(other) or not np.array_equal(first[1][0], other[1][0])


@pytest.mark.parametrize(("overrides", "key"), [
    ({"ssm": True}, "simulation.ssm"),
    ({"isolation": "subprocess"}, "simulation.isolation"),
    ({"junction_type": "right_before_left"}, "scenario.junction_type"),
    ({"traffic": {"sigma": 0.1}}, "traffic.sigma"),
    ({"traffic": {"max_speed": 20.0}}, "traffic.max_speed"),
])
def test_sumo_only_settings_are_refused_at_creation(overrides, key):
    with pytest.raises(ConfigError, match=rf"{key} = .* is not supported by simulation.backend = 'highway'"):
        gym.make(ENV_ID, backend="highway", **overrides)
    env = gym.make(ENV_ID, backend="highway")
    try:
        if "traffic" in overrides:  # per-episode options go through the same check
            with pytest.raises(ConfigError, match=key):
                env.reset(seed=0, options=overrides)
    finally:
        env.close()


def test_fast_road_decides_exactly_as_highway_envs_own(monkeypatch):
    """IntersectionRoad / IntersectionNetwork are speed-ups only: with highway-env's own methods swapped back in,
    the same seeded episodes come out bit for bit."""
    config = IntersectionConfig.from_dict({"traffic": {"vehicles_per_hour": 500}, "warmup": 10.0})

    def episodes():
        out = []
        for seed, route in ((0, "left"), (1, "straight")):
            backend, rng = HighwayBackend(config), np.random.default_rng(seed)
            snapshots = [backend.reset(config, seed, route)]
            for _ in range(30):
                snapshots.append(backend.step(float(rng.choice([-3.0, 0.0, 2.0]))))
                if snapshots[-1].crashed or snapshots[-1].arrived:
                    break
            out.append([(s.ego.position.tolist(), s.ego.speed, s.vehicles.ids, s.vehicles.positions.tolist(),
                         s.vehicles.speeds.tolist(), s.crashed) for s in snapshots])
        return out

    fast = episodes()
    monkeypatch.setattr(IntersectionRoad, "step", RegulatedRoad.step)
    monkeypatch.setattr(IntersectionRoad, "enforce_road_rules", RegulatedRoad.enforce_road_rules)
    monkeypatch.setattr(IntersectionNetwork, "get_closest_lane_index", RoadNetwork.get_closest_lane_index)
    assert episodes() == fast


def test_background_turn_signals_show_the_planned_manoeuvre_until_the_exit_arm():
    config = IntersectionConfig.from_dict({"traffic": {"vehicles_per_hour": 600}})
    backend = HighwayBackend(config)
    backend.reset(config, 5, "straight")
    seen = set()
    for _ in range(20):
        snapshot = backend.step(-3.0)
        on_exit = {v.name for v in backend.road.vehicles if v.lane_index[0].startswith("il")}
        for name, signal in zip(snapshot.vehicles.ids, snapshot.vehicles.turn_signals):
            manoeuvre = name.split("_")[1].split(".")[0]
            assert signal == (0 if name in on_exit else ROUTE_CODE[manoeuvre])
            seen.add((manoeuvre, name in on_exit))
    assert {("left", False), ("right", False)} <= seen


# -- cross-backend suite ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("overrides", [{}, {"history_length": 4, "action_set": "with_hard_brake"}],
                         ids=["default", "history_hard_brake"])
def test_spaces_and_info_keys_are_the_same_on_both_backends(overrides):
    spaces, keys = {}, {}
    for backend in BACKENDS:
        env = gym.make(ENV_ID, backend=backend, **overrides)
        try:
            records = run_episode(env, KEEP, seed=1)
            spaces[backend] = (env.observation_space, env.action_space)
            keys[backend] = [set(records[0][4]), set(records[1][4]), set(records[-1][4])]
            assert all(env.observation_space.contains(r[0]) for r in records)
        finally:
            env.close()
    assert spaces["sumo"] == spaces["highway"]
    assert keys["sumo"][:2] == keys["highway"][:2]
    # last step: the same keys, plus collision_with where that episode ended in a collision
    assert keys["sumo"][2] - {"collision_with"} == keys["highway"][2] - {"collision_with"}


# The ego's final centre lies on its exit arm, driving away, on the right-hand lane, on both backends.
EXIT_POSE = {"left": (lambda x, y: x < 0 and y > 0, np.pi), "straight": (lambda x, y: y > 0 and x > 0, np.pi / 2),
             "right": (lambda x, y: x > 0 and y < 0, 0.0)}


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("route", ROUTES)
def test_constant_speed_on_an_empty_road_arrives_on_time(backend, route):
    """Arrival is detected at the first simulator step at or past the arrival point, so it is at most one
    step_length (0.1 s) after route_length / speed; a second step of slack covers the path of highway-env's
    lane-keeping on the arcs (its centre, not its lane, drives the arc). The routes differ by geometry (SUMO's
    arms are 100 m with a 7.2 m junction, highway-env's 111 m with 11 m), so each is compared with its own."""
    env = gym.make(ENV_ID, backend=backend, ego_route=route, traffic={"vehicles_per_hour": 0})
    try:
        records = run_episode(env, KEEP, seed=0)
        config = env.unwrapped.config
    finally:
        env.close()
    first, last = records[0][4], records[-1][4]
    expected = first["route_length"] / config.ego.initial_speed
    assert last["is_success"] and not last["crashed"]
    assert expected <= last["time"] + 1e-9 <= expected + 2 * config.simulation.step_length
    assert all(abs(r[4]["speed"] - config.ego.initial_speed) < 1e-6 for r in records)
    assert last["route_progress"] == pytest.approx(last["route_length"])
    on_arm, heading = EXIT_POSE[route]
    assert on_arm(*last["position"])
    assert np.cos(last["heading"] - heading) > 0.99
    assert np.isinf(last["nearest_gap"]) and last["rewards"]["arrival"] == config.reward.arrival


@pytest.mark.parametrize("backend", BACKENDS)
def test_naive_policies_fail_as_expected_with_traffic(backend):
    env = gym.make(ENV_ID, backend=backend)
    try:
        accelerate = [run_episode(env, ACCELERATE, seed)[-1][4] for seed in range(100, 112)]
        decelerate = outcome_rates(env, DECELERATE, range(100, 102))
    finally:
        env.close()
    collisions = [info for info in accelerate if info["crashed"]]
    assert 0 < len(collisions) < len(accelerate)  # always accelerate: collides sometimes, gets through sometimes
    assert all(isinstance(info["collision_with"], str) for info in collisions)
    assert all(info["rewards"]["collision"] == -10.0 for info in collisions)
    assert decelerate["timeout"] == 1.0


def test_highway_envs_own_driver_as_the_ego_arrives_in_nearly_all_seeds():
    """ego.control="simulator" on this backend: highway-env's IDM with its yielding rules drives the ego. Unlike SUMO's
    driver it is not collision-free (39 of seeds 100-139 arrive; in seed 108 a follower that does not see the ego
    across a lane boundary runs into it), so the bound is looser than the SUMO backend's."""
    env = gym.make(ENV_ID, backend="highway", ego={"control": "simulator"})
    try:
        rates = outcome_rates(env, KEEP, range(104, 110))  # includes seed 108
    finally:
        env.close()
    assert rates["timeout"] == 0.0
    assert rates["success"] >= 0.8


def test_geometry_is_highway_envs_intersection_in_our_frame():
    backend = HighwayBackend(IntersectionConfig.from_dict({"backend": "highway"}))
    assert (backend.geometry.arm_length, backend.geometry.lane_width, backend.geometry.junction_half_size) == (
        111.0, 4.0, 11.0)
    config = IntersectionConfig.from_dict({"backend": "highway", "traffic": {"vehicles_per_hour": 0}})
    snapshot = backend.reset(config, 0, "left")
    # Inserted at the start of the south arm (rear on its first metre), right of the axis, heading north.
    np.testing.assert_allclose(snapshot.ego.position, [2.0, -111.0 + config.ego.length / 2])
    assert snapshot.ego.heading == pytest.approx(np.pi / 2)
    network = highway_backend.intersection_network()
    turn = {"left": np.pi / 2, "straight": 0.0, "right": -np.pi / 2}
    for arm in HIGHWAY_ARMS:  # highway-env's lanes from each arm turn as geometry.exit_arm says, to that arm
        for manoeuvre in ROUTES:
            approach, connector, exit_lane = (network.get_lane(i) for i in highway_backend._route_lanes(arm, manoeuvre))
            heading_in = -connector.heading_at(0.0)  # our frame: y north
            heading_out = -connector.heading_at(connector.length)
            assert np.isclose(np.remainder(heading_out - heading_in + np.pi, 2 * np.pi) - np.pi, turn[manoeuvre])
            outward = np.array(ARM_DIRECTIONS[exit_arm(arm, manoeuvre)])
            end = exit_lane.position(exit_lane.length, 0.0) * np.array([1.0, -1.0])
            assert float(np.dot(end, outward)) == pytest.approx(111.0)


# -- stock highway-env is left unchanged --------------------------------------------------------------------------
def _stock_rollout(env_id: str) -> list[np.ndarray]:
    env = gym.make(env_id)
    try:
        obs, _ = env.reset(seed=0)
        observations = [obs]
        for _ in range(3):
            obs, *_ = env.step(1)
            observations.append(obs)
        return observations
    finally:
        env.close()


def test_stock_highway_env_behaves_the_same_after_our_env_ran():
    before_rollouts = {env_id: _stock_rollout(env_id) for env_id in ("intersection-v0", "highway-v0")}
    before = _class_state()
    env = gym.make(ENV_ID, backend="highway", traffic={"vehicles_per_hour": 600}, ego={"control": "simulator"})
    try:
        run_episode(env, KEEP, seed=0)
        env.reset(seed=1, options={"ego_route": "left"})
    finally:
        env.close()
    after = _class_state()
    for cls in HIGHWAY_CLASSES:
        assert before[cls].keys() == after[cls].keys(), cls
        changed = [name for name in before[cls] if before[cls][name] is not after[cls][name]]
        assert not changed, f"{cls.__name__} attributes changed: {changed}"
    for env_id, observations in before_rollouts.items():
        again = _stock_rollout(env_id)
        assert len(again) == len(observations)
        for a, b in zip(observations, again):
            np.testing.assert_array_equal(a, b)


def test_stock_intersection_env_does_mutate_idm_so_the_check_above_can_see_it():
    """Sanity of the test above: highway-env's own intersection env rewrites IDMVehicle's class attributes
    (DISTANCE_WANTED 10 -> 7, COMFORT_ACC_MAX 3 -> 6, COMFORT_ACC_MIN -5 -> -3) and our subclass ignores that."""
    IDMVehicle.DISTANCE_WANTED = 10.0
    env = gym.make("intersection-v0")
    try:
        env.reset(seed=0)
    finally:
        env.close()
    assert IDMVehicle.DISTANCE_WANTED == 7
    assert highway_backend.IntersectionIDMVehicle.DISTANCE_WANTED == 7.0
    assert highway_backend.IntersectionIDMVehicle.COMFORT_ACC_MIN == -3.0
