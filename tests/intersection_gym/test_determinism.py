"""Same seed, same episode: across reruns and across env instances."""

import pickle
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from intersection_gym.actions import KEEP
from intersection_gym.backends import sumo_backend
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


@pytest.mark.parametrize("backend", ["sumo", "highway"])
def test_the_deprecated_ego_control_sumo_gives_the_same_episode_as_simulator(backend):
    """``ego.control="sumo"``, the old name of ``"simulator"``, drives the same episode (seeded, a few decisions)."""
    runs = []
    for control in ("simulator", "sumo"):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            env = gym.make("UnsignalisedIntersection-v0", backend=backend, ego={"control": control})
        deprecations = [w for w in caught if issubclass(w.category, DeprecationWarning)]
        assert len(deprecations) == (control == "sumo")
        assert all("use ego.control = 'simulator'" in str(w.message) and w.filename == __file__ for w in deprecations)
        try:
            assert env.unwrapped.config.ego.control == "simulator"
            observation, info = env.reset(seed=11)
            steps = [(observation, 0.0, False, False, info)]
            for _ in range(8):
                steps.append(env.step(KEEP))
                if steps[-1][2] or steps[-1][3]:
                    break
        finally:
            env.close()
        runs.append(steps)
    assert all("expert_action" in step[4] for step in runs[0][1:])  # the simulator's driver drove
    assert_same_episode(*runs)


_ROADS = ({}, {"initial_road": "populated", "warmup": 2.0})  # traffic overrides: the empty and the populated road
_UNHELD_EPISODES = f"""
import pickle, sys
import gymnasium as gym
from intersection_gym.backends import sumo_backend
from tests.conftest import run_scripted
sumo_backend._xml_parser_held = False  # as if the hold had been tried and not taken: SUMO's own load() cycle
runs = []
for traffic in {_ROADS!r}:
    env = gym.make("UnsignalisedIntersection-v0", traffic=traffic)
    runs.append([run_scripted(env, seed) for seed in (0, 5)])
    env.close()
assert sumo_backend._xml_parser_held is False
with open(sys.argv[1], "wb") as out:
    pickle.dump(runs, out)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the hold finds libsumo's Xerces in /proc/self/maps")
def test_holding_the_xml_parser_between_loads_changes_nothing_but_the_time(tmp_path):
    """SUMO's XML parser stays initialised between loads in this process (the hold takes with the libsumo wheel),
    and a process without the hold drives the same episodes, on the empty and on the populated road."""
    out = tmp_path / "unheld.pkl"
    result = subprocess.run([sys.executable, "-c", _UNHELD_EPISODES, str(out)], capture_output=True, text=True,
                            timeout=120, cwd=Path(__file__).parents[2])
    assert result.returncode == 0, result.stderr
    with out.open("rb") as file:
        unheld = pickle.load(file)  # written by the child above, a file of this test
    for traffic, episodes in zip(_ROADS, unheld):
        env = gym.make("UnsignalisedIntersection-v0", traffic=traffic)
        try:
            for seed, episode in zip((0, 5), episodes):
                assert_same_episode(run_scripted(env, seed), episode)
        finally:
            env.close()
    assert sumo_backend._xml_parser_held is True
