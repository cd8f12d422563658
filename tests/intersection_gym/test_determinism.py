"""Same seed, same episode: across reruns and across env instances."""

import gymnasium as gym
import numpy as np

from tests.conftest import assert_same_episode, run_scripted


def test_same_seed_same_episode_in_one_env():
    env = gym.make("UnsignalisedIntersection-v0", ssm=True)
    try:
        first, other, again = run_scripted(env, 3), run_scripted(env, 4), run_scripted(env, 3)
    finally:
        env.close()
    assert_same_episode(first, again)
    assert not np.array_equal(first[1][0], other[1][0]) or len(first) != len(other)


def test_same_seed_same_episode_across_instances():
    runs = []
    for _ in range(2):
        env = gym.make("UnsignalisedIntersection-v0")
        try:
            runs.append([run_scripted(env, seed) for seed in (0, 1)])
        finally:
            env.close()
    for a, b in zip(*runs):
        assert_same_episode(a, b)


def test_in_process_and_worker_process_give_the_same_episode():
    env = gym.make("UnsignalisedIntersection-v0", isolation="in_process")
    worker = gym.make("UnsignalisedIntersection-v0", isolation="subprocess")
    try:
        assert_same_episode(run_scripted(env, 7), run_scripted(worker, 7))
    finally:
        env.close()
        worker.close()
