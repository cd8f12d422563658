"""The env is a real task at the default (moderate) traffic: naive policies fail in the expected ways, SUMO's own
driver succeeds."""

import gymnasium as gym
import pytest

from intersection_gym.actions import ACCELERATE, DECELERATE, KEEP
from tests.conftest import outcome_rates

SEEDS = range(100, 160)


@pytest.fixture(scope="module")
def env():
    env = gym.make("UnsignalisedIntersection-v0")
    yield env
    env.close()


def test_always_accelerate_collides_in_a_clear_share(env):
    rates = outcome_rates(env, ACCELERATE, SEEDS)
    print(f"always accelerate over {len(SEEDS)} seeds: {rates}")
    assert rates["collision"] >= 0.1  # 20% over seeds 100-199


def test_always_decelerate_times_out(env):
    rates = outcome_rates(env, DECELERATE, SEEDS[:10])
    print(f"always decelerate: {rates}")
    assert rates["timeout"] == 1.0


def test_sumo_driver_arrives_safely_in_nearly_all_seeds():
    env = gym.make("UnsignalisedIntersection-v0", ego={"control": "simulator"})
    try:
        rates = outcome_rates(env, KEEP, SEEDS)
    finally:
        env.close()
    print(f"SUMO's driver as the ego: {rates}")
    assert rates["collision"] == 0.0
    assert rates["success"] >= 0.95
