"""Gymnasium's and SB3's env checkers on the default config and every documented variant."""

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

VARIANTS = {
    "default": {},
    "right_before_left": {"junction_type": "right_before_left"},
    "allway_stop": {"junction_type": "allway_stop"},
    "left": {"ego_route": "left"},
    "straight": {"ego_route": "straight"},
    "right": {"ego_route": "right"},
    "history": {"history_length": 4},
    "hard_brake": {"action_set": "with_hard_brake"},
    "ssm": {"ssm": True},
    "simulator_driver": {"ego": {"control": "simulator"}},
    "populated_start": {"traffic": {"initial_road": "populated", "warmup": 5.0}},
    "occluded": {"config": "occluded"},
    "occluded_by_vehicles": {"config": "occluded", "observation": {"occlusion_by_vehicles": True}},
    "occluded_highway": {"simulation": {"backend": "highway"},
                         "observation": {"occlusion": 3.0, "perception_range": 50.0, "noise": {"position": 0.5},
                                         "dropout": 0.05}},
}


@pytest.mark.parametrize("name", VARIANTS)
def test_checkers_pass(name):
    env = gym.make("UnsignalisedIntersection-v0", **VARIANTS[name])
    try:
        gym_check_env(env.unwrapped, skip_render_check=True)
        sb3_check_env(env.unwrapped, warn=True)
    finally:
        env.close()


def test_string_entry_point_and_spaces():
    env = gym.make("intersection_gym:UnsignalisedIntersection-v0", history_length=3)
    try:
        assert env.observation_space.shape == (3, 8, 12)
        assert env.action_space == gym.spaces.Discrete(3)
        obs, _ = env.reset(seed=0)
        assert obs.shape == (3, 8, 12) and obs.dtype.name == "float32"
    finally:
        env.close()


def test_render_check_passes_with_rgb_array():
    env = gym.make("UnsignalisedIntersection-v0", render_mode="rgb_array")
    try:
        gym_check_env(env.unwrapped)
    finally:
        env.close()
