"""Creating and closing envs leaves no processes, file descriptors or temporary files behind; close() is idempotent."""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import tempfile
import time
from multiprocessing import resource_tracker

import gymnasium as gym
import pytest

from tests.reliability.conftest import child_processes, open_fds, process_exists

N_ENVS = {"in_process": 12, "subprocess": 8}  # 20 envs in all (a worker takes about 1 s to start)


@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    """The envs' temporary files go to an empty directory of their own (spawned workers get it from TMPDIR)."""
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    return tmp_path


@pytest.mark.parametrize("isolation", ["in_process", "subprocess"])
def test_creating_and_closing_envs_leaks_nothing(isolation, private_tmp):
    resource_tracker.ensure_running()  # multiprocessing's one helper per process, started by the first worker
    env = gym.make("UnsignalisedIntersection-v0", isolation=isolation)  # imports and first start outside the count
    env.close()
    children, fds = child_processes(), open_fds()
    workers = []
    for i in range(N_ENVS[isolation]):
        env = gym.make("UnsignalisedIntersection-v0", isolation=isolation)
        env.reset(seed=i)
        env.step(2)
        process = getattr(env.unwrapped._backend, "_process", None)
        workers.append(process.pid if process is not None else None)
        env.close()
        env.close()  # twice is safe
    deadline = time.monotonic() + 5
    while child_processes() != children and time.monotonic() < deadline:
        time.sleep(0.05)
    assert child_processes() == children
    assert open_fds() <= fds
    assert list(private_tmp.iterdir()) == []
    if isolation == "subprocess":
        assert all(pid is not None and not process_exists(pid) for pid in workers)


def test_close_is_safe_in_any_state(private_tmp):
    never_reset = gym.make("UnsignalisedIntersection-v0", isolation="subprocess")
    never_reset.close()
    never_reset.close()
    mid_episode = gym.make("UnsignalisedIntersection-v0", isolation="subprocess")
    mid_episode.reset(seed=0)
    mid_episode.step(1)
    worker = mid_episode.unwrapped._backend._process
    worker.kill()  # a dead worker
    worker.join()
    mid_episode.close()
    mid_episode.close()
    with pytest.raises(RuntimeError, match="closed env"):
        mid_episode.reset(seed=0)
    highway = gym.make("UnsignalisedIntersection-v0", backend="highway")
    highway.close()
    highway.close()
    assert list(private_tmp.iterdir()) == []


def test_an_env_dropped_without_close_releases_libsumo_its_worker_and_its_files(private_tmp):
    """A notebook cell that re-runs ``env = gym.make(...)``: the old env is garbage, never closed."""
    for _ in range(2):
        env = gym.make("UnsignalisedIntersection-v0", isolation="in_process")
        env.reset(seed=0)
        env.step(1)
        del env
        gc.collect()  # the env's wrappers may hold reference cycles
    assert list(private_tmp.iterdir()) == []  # the in-process simulation's working folder went with it
    env = gym.make("UnsignalisedIntersection-v0", isolation="subprocess")
    env.reset(seed=0)
    worker = env.unwrapped._backend._process.pid
    del env
    gc.collect()
    deadline = time.monotonic() + 10
    while process_exists(worker) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not process_exists(worker)
    assert list(private_tmp.iterdir()) == []


WORKER_OWNER = """
import gymnasium as gym, os, sys, time
import intersection_gym
if __name__ == "__main__":
    env = gym.make("UnsignalisedIntersection-v0", isolation="subprocess")
    env.reset(seed=0)
    print(env.unwrapped._backend._process.pid, flush=True)
    os._exit(1) if sys.argv[1] == "exit" else time.sleep(60)
"""


@pytest.mark.parametrize("how", ["exit", "kill"])
def test_a_worker_does_not_outlive_its_env_process(how, tmp_path):
    """A worker whose parent dies without closing (os._exit, SIGKILL) sees its pipe end and exits."""
    script = tmp_path / "owner.py"
    script.write_text(WORKER_OWNER)
    owner = subprocess.Popen([sys.executable, str(script), how], stdout=subprocess.PIPE, text=True,
                             cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    try:
        worker = int(owner.stdout.readline())
        if how == "kill":
            owner.kill()
        owner.wait(timeout=20)
        deadline = time.monotonic() + 10
        while process_exists(worker) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not process_exists(worker)
    finally:
        if owner.poll() is None:
            owner.kill()
            owner.wait()


def test_copying_or_pickling_a_sumo_env_is_refused_clearly():
    """A copy would share this process's one libsumo simulation (or the worker) with the original."""
    import copy
    import pickle

    first = gym.make("UnsignalisedIntersection-v0")  # in this process
    second = gym.make("UnsignalisedIntersection-v0")  # in a worker
    try:
        for env in (first, second):
            for duplicate in (copy.deepcopy, pickle.dumps):
                with pytest.raises(TypeError, match="a SUMO-backed env cannot be copied or pickled"):
                    duplicate(env)
        highway = gym.make("UnsignalisedIntersection-v0", backend="highway")
        highway.reset(seed=0)
        twin = copy.deepcopy(highway)  # pure Python: an independent copy
        assert twin.step(2)[0].tolist() == highway.step(2)[0].tolist()
    finally:
        first.close()
        second.close()


FORKING_OWNER = """
import os, gymnasium as gym, intersection_gym
env = gym.make("UnsignalisedIntersection-v0", isolation="in_process")
env.reset(seed=0)
workdir = env.unwrapped._backend._workdir
if os.fork() == 0:
    del env  # the child's copy is garbage, and its finalisers run again at its (normal) exit
    raise SystemExit(0)
os.wait()
env.step(1)  # the parent's simulation and route file are untouched
print(workdir.exists())
env.close()
print(workdir.exists())
"""


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_a_forked_child_leaves_its_parents_simulation_and_files_alone(tmp_path):
    script = tmp_path / "forking_owner.py"
    script.write_text(FORKING_OWNER)
    result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120,
                            cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.split() == ["True", "False"]
