"""Simulator failures mid-episode: a clear error naming the env, the backend and the seeds, then a working reset."""

from __future__ import annotations

import os
import pickle
import re
import signal

import gymnasium as gym
import libsumo
import numpy as np
import pytest

from intersection_gym.backends.base import BackendError, SimulatorError
from intersection_gym.backends.highway_backend import HighwayBackend
from intersection_gym.backends.process_backend import ProcessBackend
from intersection_gym.backends.sumo_backend import SumoBackend
from tests.reliability.conftest import child_processes, deadline, process_exists

ACTIONS = [2, 2, 1, 0, 2, 1, 1, 2, 0, 2]
SEED = 3


def scripted(env, seed: int = SEED, steps: int = 10) -> list[np.ndarray]:
    """Observations of ``reset(seed)`` and up to ``steps`` scripted actions."""
    obs, _ = env.reset(seed=seed)
    observations = [obs]
    for action in ACTIONS[:steps]:
        obs, _, terminated, truncated, _ = env.step(action)
        observations.append(obs)
        if terminated or truncated:
            break
    return observations


def assert_same(a: list[np.ndarray], b: list[np.ndarray]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


class FailOnce:
    """Replaces a function; the ``at``-th call raises ``error``, every other call goes to the original."""

    def __init__(self, original, error: Exception, at: int = 1) -> None:
        self.original, self.error, self.at, self.calls = original, error, at, 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        if self.calls == self.at:
            raise self.error
        return self.original(*args, **kwargs)


@pytest.fixture
def sumo_env():
    env = gym.make("UnsignalisedIntersection-v0", isolation="in_process")
    assert isinstance(env.unwrapped._backend, SumoBackend)
    yield env
    env.close()


def test_libsumo_error_mid_episode_names_env_backend_and_seeds(sumo_env, monkeypatch):
    reference = scripted(sumo_env)
    _, info = sumo_env.reset(seed=SEED)
    sumo_env.step(2)
    sumo_env.step(2)
    monkeypatch.setattr(libsumo, "simulationStep",
                        FailOnce(libsumo.simulationStep, libsumo.TraCIException("injected failure")))
    with pytest.raises(SimulatorError) as caught:
        sumo_env.step(1)
    error = caught.value
    message = str(error)
    assert isinstance(error, BackendError)
    assert message.startswith("UnsignalisedIntersection-v0 (backend 'sumo', SumoBackend in this process)")
    assert "in step() at decision 3" in message and f"reset(seed={SEED})" in message
    assert f"simulator seed {info['simulator_seed']}" in message and "TraCIException: injected failure" in message
    assert (error.seed, error.simulator_seed, error.decision, error.during) == (SEED, info["simulator_seed"], 3, "step")
    assert isinstance(error.__cause__, libsumo.TraCIException)
    with pytest.raises(RuntimeError, match="call reset"):  # the episode is over ...
        sumo_env.step(1)
    assert_same(scripted(sumo_env), reference)  # ... and reset() gives the same episodes as before the failure


def test_libsumo_error_during_reset_and_an_unseeded_episode(sumo_env, monkeypatch):
    sumo_env.reset(seed=SEED)
    monkeypatch.setattr(libsumo, "simulationStep",
                        FailOnce(libsumo.simulationStep, libsumo.FatalTraCIError("connection lost"), at=1))  # warm-up
    with pytest.raises(SimulatorError, match=rf"in reset\(\) of the episode of reset\(\) without a seed, unseeded "
                                             rf"reset no\. 1 after reset\(seed={SEED}\).*FatalTraCIError"):
        sumo_env.reset()
    monkeypatch.undo()
    reference = scripted(sumo_env, seed=7)
    assert_same(scripted(sumo_env, seed=7), reference)


def test_the_error_pickles_with_its_context(sumo_env, monkeypatch):
    """Vector-env workers send exceptions to the parent by pickling them."""
    sumo_env.reset(seed=SEED)
    monkeypatch.setattr(libsumo, "simulationStep", FailOnce(libsumo.simulationStep, libsumo.TraCIException("x")))
    with pytest.raises(SimulatorError) as caught:
        sumo_env.step(1)
    copy = pickle.loads(pickle.dumps(caught.value))
    assert str(copy) == str(caught.value) and copy.seed == SEED and copy.env_id == "UnsignalisedIntersection-v0"


def test_highway_backend_error_mid_episode(monkeypatch):
    env = gym.make("UnsignalisedIntersection-v0", backend="highway", time_limit=3.0, warmup=2.0)
    try:
        reference = scripted(env)
        env.reset(seed=SEED)
        backend = env.unwrapped._backend
        assert isinstance(backend, HighwayBackend)
        monkeypatch.setattr(backend, "_simulation_step",
                            FailOnce(backend._simulation_step, FloatingPointError("diverged"), at=3))
        with pytest.raises(SimulatorError, match=r"^UnsignalisedIntersection-v0 \(backend 'highway', HighwayBackend "
                                                 rf"in this process\).*decision 1 .*reset\(seed={SEED}\), simulator "
                                                 r"seed \d+.*FloatingPointError: diverged"):
            env.step(1)
        monkeypatch.undo()
        assert_same(scripted(env), reference)
    finally:
        env.close()


@pytest.fixture
def worker_env():
    env = gym.make("UnsignalisedIntersection-v0", isolation="subprocess")
    assert isinstance(env.unwrapped._backend, ProcessBackend)
    yield env
    env.close()


def test_killed_worker_is_reported_then_restarted_on_reset(worker_env):
    reference = scripted(worker_env)
    _, info = worker_env.reset(seed=SEED)
    worker_env.step(2)
    backend = worker_env.unwrapped._backend
    pid, workdir = backend._process.pid, backend._tmpdir
    os.kill(pid, signal.SIGKILL)
    backend._process.join()
    with deadline(20), pytest.raises(SimulatorError) as caught:
        worker_env.step(1)
    message = str(caught.value)
    assert f"(backend 'sumo', SumoBackend in worker process {pid})" in message
    assert f"reset(seed={SEED}), simulator seed {info['simulator_seed']}" in message
    assert re.search(rf"worker process \(pid {pid}\) (died|is gone)", message)
    with deadline(20):
        assert_same(scripted(worker_env), reference)  # a new worker, the same episodes
    assert backend._process.pid != pid and not process_exists(pid)
    assert not os.path.exists(workdir)  # the killed worker's temporary files are gone too


def test_interrupted_worker_call_is_not_answered_by_its_late_reply(worker_env, monkeypatch):
    """Ctrl-C (KeyboardInterrupt) while the worker computes a step: its reply arrives later and must not be taken
    for the reply to the next call."""
    reference = scripted(worker_env)
    worker_env.reset(seed=SEED)
    backend = worker_env.unwrapped._backend
    pid = backend._process.pid

    def interrupted(method):
        raise KeyboardInterrupt

    monkeypatch.setattr(backend, "_receive", interrupted)
    with pytest.raises(KeyboardInterrupt):
        worker_env.step(1)
    monkeypatch.undo()
    with pytest.raises(SimulatorError, match="an earlier 'step' call .* got no reply"):
        worker_env.step(1)
    assert_same(scripted(worker_env), reference)
    assert backend._process.pid != pid


def _kill_first_worker(processes) -> None:
    os.kill(processes[0].pid, signal.SIGKILL)
    processes[0].join()


def test_gymnasium_async_vector_env_with_a_killed_worker_raises_instead_of_hanging():
    before = set(child_processes())
    envs = gym.make_vec("intersection_gym:UnsignalisedIntersection-v0", num_envs=2, vectorization_mode="async")
    try:
        envs.reset(seed=[0, 1])
        _kill_first_worker(envs.processes)
        with deadline(20), pytest.raises((BrokenPipeError, EOFError, ConnectionError)):
            envs.step(np.array([1, 1]))
    finally:
        envs.close(terminate=True)  # a plain close() raises BrokenPipeError too (docs/reliability.md)
    assert set(child_processes()) <= before


def test_sb3_subproc_vec_env_with_a_killed_worker_raises_instead_of_hanging():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    def make():
        return gym.make("intersection_gym:UnsignalisedIntersection-v0")

    envs = SubprocVecEnv([make, make], start_method="fork")  # fork: no second start-up of torch in the workers
    pids = [p.pid for p in envs.processes]
    try:
        envs.reset()
        _kill_first_worker(envs.processes)
        with deadline(20), pytest.raises((BrokenPipeError, EOFError, ConnectionError)):
            envs.step(np.array([1, 1]))
    finally:  # SubprocVecEnv.close() would raise on the dead pipe and leave the other worker running
        for process in envs.processes:
            process.terminate()
            process.join()
        for remote in envs.remotes:
            remote.close()
        envs.closed = True
    assert not any(process_exists(pid) for pid in pids)
