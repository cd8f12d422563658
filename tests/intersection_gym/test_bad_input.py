"""Bad actions, stepping out of order, bad reset options and render modes get clear errors."""

import gymnasium as gym
import numpy as np
import pytest

from intersection_gym.config import ConfigError
from intersection_gym.env import UnsignalisedIntersectionEnv
from tests.conftest import run_episode


@pytest.fixture(scope="module")
def env():
    env = UnsignalisedIntersectionEnv()
    yield env
    env.close()


@pytest.mark.parametrize("action", [3, -1, 1.0, "keep", None, np.array([1, 2]), True, np.bool_(False), np.array(True)])
def test_invalid_actions_are_rejected_with_the_value(env, action):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action = .* is invalid; expected an integer in \[0, 2\]"):
        env.step(action)


def test_numpy_integer_actions_are_accepted(env):
    env.reset(seed=0)
    env.step(np.int64(2))
    env.step(np.array(1))


def test_step_after_the_episode_ended_raises(env):
    run_episode(env, action=0, seed=1)
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step(1)
    env.reset(seed=1)  # and the env is usable again
    env.step(1)


def test_step_before_reset_raises():
    env = UnsignalisedIntersectionEnv()
    try:
        with pytest.raises(RuntimeError, match="call reset"):
            env.step(1)
    finally:
        env.close()


@pytest.mark.parametrize("render_mode", ["rgb_array", None])
def test_a_closed_env_says_so_on_step_reset_and_render(render_mode):
    env = UnsignalisedIntersectionEnv(render_mode=render_mode)
    env.reset(seed=0)
    env.close()
    for call in (lambda: env.step(1), lambda: env.reset(seed=0), env.render):
        with pytest.raises(RuntimeError, match="called on a closed env; create a new one"):
            call()


def test_a_demand_too_small_for_six_decimals_still_loads(env):
    """0.002 vehicles/hour is a SUMO flow probability of 1.4e-7 per second: written as 0.000000 SUMO refused it."""
    _, info = env.reset(seed=1, options={"traffic": {"vehicles_per_hour": 0.002}})
    assert info["nearest_gap"] == float("inf")


def test_reset_options_change_one_episode_only(env):
    _, info = env.reset(seed=0, options={"ego_route": "left", "traffic": {"vehicles_per_hour": 0}})
    assert info["route"] == "left" and info["nearest_gap"] == float("inf")
    _, info = env.reset(seed=0)
    assert info["nearest_gap"] < float("inf")


@pytest.mark.parametrize(("options", "message"), [
    ({"history_length": 2}, "reset option 'history_length' cannot change per episode"),
    ({"ego_route": "backwards"}, "scenario.ego_route = 'backwards' is not allowed"),
])
def test_bad_reset_options(env, options, message):
    with pytest.raises(ConfigError, match=message):
        env.reset(seed=0, options=options)


def test_unknown_render_mode_and_config_key():
    with pytest.raises(ConfigError, match="render_mode = 'ansi' is not supported"):
        gym.make("UnsignalisedIntersection-v0", render_mode="ansi")
    with pytest.raises(ConfigError, match="unknown config key 'vehicle_per_hour'"):
        gym.make("UnsignalisedIntersection-v0", vehicle_per_hour=100)


def test_a_refused_reset_ends_the_running_episode_and_keeps_the_seed_stream(env):
    env.reset(seed=0)
    env.step(1)
    with pytest.raises(ConfigError):
        env.reset(seed=1, options={"ego_route": "backwards"})
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(1)  # not the old episode going on
    _, info = env.reset(seed=1)
    fresh = UnsignalisedIntersectionEnv()
    try:
        assert info["simulator_seed"] == fresh.reset(seed=1)[1]["simulator_seed"]
    finally:
        fresh.close()
