"""libsumo holds one simulation per process: several envs must each get their own, never share one silently."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import SubprocVecEnv

from intersection_gym.backends.base import BackendError
from intersection_gym.backends.process_backend import ProcessBackend
from intersection_gym.backends.sumo_backend import LibsumoInUseError, SumoBackend
from tests.conftest import run_episode


def test_second_env_runs_in_a_worker_and_both_are_independent():
    first = gym.make("UnsignalisedIntersection-v0")
    second = gym.make("UnsignalisedIntersection-v0")
    try:
        assert isinstance(first.unwrapped._backend, SumoBackend)
        assert isinstance(second.unwrapped._backend, ProcessBackend)
        # Interleaved stepping must equal running each alone.
        first.reset(seed=11)
        second.reset(seed=12)
        interleaved_a, interleaved_b = [], []
        for _ in range(10):
            interleaved_a.append(first.step(1)[0])
            interleaved_b.append(second.step(0)[0])
        alone_a = [r[0] for r in run_episode(first, action=1, seed=11)[1:11]]
        alone_b = [r[0] for r in run_episode(second, action=0, seed=12)[1:11]]
        np.testing.assert_array_equal(np.stack(interleaved_a), np.stack(alone_a))
        np.testing.assert_array_equal(np.stack(interleaved_b), np.stack(alone_b))
        assert not np.array_equal(np.stack(alone_a), np.stack(alone_b))
    finally:
        first.close()
        second.close()


def test_in_process_isolation_refuses_a_second_simulation_loudly():
    first = gym.make("UnsignalisedIntersection-v0")
    try:
        with pytest.raises(LibsumoInUseError, match="one simulation per process"):
            gym.make("UnsignalisedIntersection-v0", isolation="in_process")
    finally:
        first.close()
    again = gym.make("UnsignalisedIntersection-v0", isolation="in_process")  # free again after close
    again.close()


def test_worker_errors_surface_with_their_message():
    env = gym.make("UnsignalisedIntersection-v0", isolation="subprocess")
    try:
        env.reset(seed=0)
        backend = env.unwrapped._backend
        backend._process.kill()
        backend._process.join()
        with pytest.raises(BackendError, match="worker process .* (died|is gone)"):
            env.step(1)
    finally:
        env.close()


def test_gymnasium_async_vector_env():
    envs = gym.make_vec("UnsignalisedIntersection-v0", num_envs=2, vectorization_mode="async")
    try:
        obs, infos = envs.reset(seed=[0, 1])
        assert obs.shape == (2, 8, 12)
        for _ in range(30):
            obs, rewards, terminated, truncated, infos = envs.step(np.array([2, 1]))
        assert obs.shape == (2, 8, 12) and rewards.shape == (2,)
    finally:
        envs.close()


def test_sb3_subproc_vec_env():
    def make():  # workers start fresh (forkserver): the "module:" prefix imports and registers the env there
        return gym.make("intersection_gym:UnsignalisedIntersection-v0")

    envs = SubprocVecEnv([make, make])
    try:
        envs.seed(5)
        obs = envs.reset()
        for _ in range(30):
            obs, rewards, dones, infos = envs.step(np.array([2, 2]))
        assert obs.shape == (2, 8, 12)
        assert all("is_success" in info for info in infos)
    finally:
        envs.close()
