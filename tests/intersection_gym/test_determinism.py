"""Same seed, same episode: across reruns and across env instances."""

import gymnasium as gym
import numpy as np

from tests.conftest import run_episode

ACTIONS = [2, 2, 1, 0, 0, 1, 2, 2, 2, 1] * 10


def _scripted(env, seed):
    step = iter(range(10_000))
    return run_episode(env, seed=seed, policy=lambda obs: ACTIONS[next(step) % len(ACTIONS)])


def _assert_same(a, b):
    assert len(a) == len(b)
    for (obs_a, r_a, te_a, tr_a, info_a), (obs_b, r_b, te_b, tr_b, info_b) in zip(a, b):
        np.testing.assert_array_equal(obs_a, obs_b)
        assert (r_a, te_a, tr_a) == (r_b, te_b, tr_b)
        assert info_a.keys() == info_b.keys()
        for key in info_a:
            np.testing.assert_equal(info_a[key], info_b[key])


def test_same_seed_same_episode_in_one_env():
    env = gym.make("UnsignalisedIntersection-v0", ssm=True)
    try:
        first, other, again = _scripted(env, 3), _scripted(env, 4), _scripted(env, 3)
    finally:
        env.close()
    _assert_same(first, again)
    assert not np.array_equal(first[1][0], other[1][0]) or len(first) != len(other)


def test_same_seed_same_episode_across_instances():
    runs = []
    for _ in range(2):
        env = gym.make("UnsignalisedIntersection-v0")
        try:
            runs.append([_scripted(env, seed) for seed in (0, 1)])
        finally:
            env.close()
    for a, b in zip(*runs):
        _assert_same(a, b)


def test_in_process_and_worker_process_give_the_same_episode():
    env = gym.make("UnsignalisedIntersection-v0", isolation="in_process")
    worker = gym.make("UnsignalisedIntersection-v0", isolation="subprocess")
    try:
        _assert_same(_scripted(env, 7), _scripted(worker, 7))
    finally:
        env.close()
        worker.close()
