"""Same seeds, same episodes: fresh envs on both backends, whatever order the seeds come in."""

from __future__ import annotations

import gymnasium as gym
import pytest

ACTIONS = [2, 2, 1, 0, 0, 1, 2, 2, 2, 1]
BACKENDS = {"sumo": {"isolation": "in_process"},
            "highway": {"backend": "highway", "time_limit": 5.0, "warmup": 5.0}}  # highway: short, it is slow


def summaries(overrides: dict, seeds: list[int]) -> dict[int, tuple]:
    """Per seed: the episode summary and every reward of a scripted episode, in a fresh env."""
    env = gym.make("UnsignalisedIntersection-v0", **overrides)
    try:
        out = {}
        for seed in seeds:
            env.reset(seed=seed)
            rewards, step = [], 0
            while True:
                _, reward, terminated, truncated, info = env.step(ACTIONS[step % len(ACTIONS)])
                rewards.append(reward)
                step += 1
                if terminated or truncated:
                    out[seed] = (info["episode_summary"], rewards)
                    break
        return out
    finally:
        env.close()


@pytest.mark.parametrize("backend", sorted(BACKENDS))
def test_same_seeds_give_the_same_episode_summaries(backend):
    first = summaries(BACKENDS[backend], [0, 1, 2])
    again = summaries(BACKENDS[backend], [2, 0, 1])
    assert first == again
    assert len({repr(s) for s in first.values()}) == 3  # and different seeds give different episodes
