import pytest

from intersection_gym.config import IntersectionConfig
from intersection_gym.reward import reward_terms


def test_terms_follow_eq14_with_configured_weights():
    config = IntersectionConfig.from_dict({"reward": {"collision": 3.0, "efficiency": 0.2, "distance": 1.0,
                                                      "arrival": 4.0, "safe_distance": 2.0}})
    terms = reward_terms(crashed=False, arrived=False, speed=13.89 / 2, gap=1.0, config=config)
    assert terms == pytest.approx({"collision": 0.0, "efficiency": 0.1, "distance": -0.5, "arrival": 0.0})
    crash = reward_terms(crashed=True, arrived=True, speed=0.0, gap=0.0, config=config)
    assert crash == pytest.approx({"collision": -3.0, "efficiency": 0.0, "distance": -1.0, "arrival": 0.0})
    arrive = reward_terms(crashed=False, arrived=True, speed=13.89, gap=float("inf"), config=config)
    assert arrive == pytest.approx({"collision": 0.0, "efficiency": 0.2, "distance": 0.0, "arrival": 4.0})


def test_env_reward_is_the_sum_of_its_terms():
    import gymnasium as gym

    env = gym.make("UnsignalisedIntersection-v0")
    try:
        env.reset(seed=2)
        for _ in range(10):
            _, reward, terminated, truncated, info = env.step(2)
            assert reward == pytest.approx(sum(info["rewards"].values()))
            if terminated or truncated:
                break
    finally:
        env.close()
