"""The dataset format: round trip, metadata, the split, atomic writes, and refusing what it should not trust."""

from __future__ import annotations

import json
import re
import shutil

import gymnasium as gym
import numpy as np
import pytest

from intersection_gym.data import dataset as ds
from intersection_gym.data.dataset import DatasetError, Episode

OBS_SPACE = gym.spaces.Box(-1.0, 1.0, (4, 12), np.float32)
ACT_SPACE = gym.spaces.Discrete(3)


def make_episodes(n: int, groups: int | None = None, seed: int = 0) -> list[Episode]:
    rng = np.random.default_rng(seed)
    episodes = []
    for i in range(n):
        t = int(rng.integers(3, 9))
        done = np.zeros(t, dtype=bool)
        done[-1] = True
        episodes.append(Episode(
            observations=rng.uniform(-1, 1, (t + 1, 4, 12)).astype(np.float32), actions=rng.integers(0, 3, t),
            rewards=rng.normal(size=t), terminations=done, truncations=np.zeros(t, dtype=bool),
            infos={"speed": rng.uniform(0, 10, t + 1), "position": rng.normal(size=(t + 1, 2)),
                   "is_success": np.r_[np.zeros(t, dtype=bool), True]},
            seed=i, group=f"g{i % groups}" if groups else None, metadata={"route": "left", "travel_time": 1.5 * i}))
    return episodes


def write(path, episodes, **kwargs):
    kwargs.setdefault("metadata", {"expert": {"name": "test"}, "seeds": {"first": 0}})
    kwargs.setdefault("env_config", {"ego": {"control": "simulator"}})
    return ds.write_dataset(path, episodes, source="sumo-expert", observation_space=OBS_SPACE,
                            action_space=ACT_SPACE, **kwargs)


def test_round_trip_keeps_every_array_and_the_metadata(tmp_path):
    episodes = make_episodes(10)
    path = write(tmp_path / "demos", episodes)
    loaded = ds.load_episodes(path)
    assert len(loaded) == 10
    for original, back in zip(episodes, loaded):
        assert back.observations.dtype == np.float32 and back.observations.shape == original.observations.shape
        np.testing.assert_array_equal(back.observations, original.observations)
        np.testing.assert_array_equal(back.actions, original.actions)
        np.testing.assert_array_equal(back.rewards, original.rewards)
        np.testing.assert_array_equal(back.terminations, original.terminations)
        np.testing.assert_array_equal(back.infos["position"], original.infos["position"])
    meta = ds.read_metadata(path)
    assert meta["source"] == "sumo-expert" and meta["format_version"] == ds.FORMAT_VERSION
    assert meta["env_config"] == {"ego": {"control": "simulator"}} and meta["expert"] == {"name": "test"}
    assert meta["packages"]["minari"] and meta["created"].endswith("+00:00")
    assert meta["total_episodes"] == 10 and meta["total_steps"] == sum(len(e) for e in episodes)
    per_episode = ds.episode_metadata(path)
    assert [m["seed"] for m in per_episode] == list(range(10))
    assert per_episode[3]["route"] == "left" and per_episode[3]["travel_time"] == 4.5


def test_split_is_7_to_3_by_group_without_leakage(tmp_path):
    episodes = make_episodes(40, groups=20)
    path = write(tmp_path / "demos", episodes, split_unit="seed")
    meta = ds.read_metadata(path)
    train, test = meta["split"]["train"], meta["split"]["test"]
    assert sorted(train + test) == list(range(40))
    groups = [m["group"] for m in ds.episode_metadata(path)]
    assert not {groups[i] for i in train} & {groups[i] for i in test}
    assert len({groups[i] for i in train}) == 14 and len({groups[i] for i in test}) == 6
    assert ds.split_indices(groups, seed=0) == (train, test)
    assert ds.split_indices(groups, seed=1) != (train, test)
    assert [e.id for e in ds.load_split(path, "test")] == test
    with pytest.raises(ValueError, match="split"):
        ds.load_split(path, "validation")


def test_split_episodes_feed_the_gpt_pretraining(tmp_path):
    from sb3_gpt.pretrain import make_windows

    path = write(tmp_path / "demos", make_episodes(10))
    train = ds.load_split(path, "train")
    windows = make_windows(train, context_length=3)
    assert len(windows) == sum(len(e.actions) for e in train)
    assert tuple(windows.obs.shape[1:]) == (4, 12)


def test_minari_loads_it_by_id_too(tmp_path, monkeypatch):
    import minari

    write(tmp_path / "sumo-expert-v0", make_episodes(3))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    assert minari.load_dataset("sumo-expert-v0").total_episodes == 3


def test_interrupted_write_leaves_nothing(tmp_path, monkeypatch):
    from minari.dataset._storages.hdf5_storage import HDF5Storage

    original = HDF5Storage.update_episodes

    def interrupted(self, episodes):
        original(self, list(episodes)[:2])
        raise KeyboardInterrupt  # e.g. Ctrl-C half-way through the episodes

    monkeypatch.setattr(HDF5Storage, "update_episodes", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write(tmp_path / "demos", make_episodes(5))
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(FileNotFoundError, match="no dataset"):
        ds.load_split(tmp_path / "demos", "train")


def test_an_incomplete_or_foreign_directory_is_refused(tmp_path):
    path = write(tmp_path / "demos", make_episodes(4))
    metadata_file = path / "data" / "metadata.json"
    raw = json.loads(metadata_file.read_text())
    # A killed writer's leftovers: Minari's files without our metadata (ours is written last).
    partial = tmp_path / "partial"
    shutil.copytree(path, partial)
    (partial / "data" / "metadata.json").write_text(json.dumps({k: v for k, v in raw.items() if k != ds.METADATA_KEY}))
    with pytest.raises(DatasetError, match="incomplete write"):
        ds.load_dataset(partial)
    # Counts that disagree (episodes missing) are refused too.
    short = dict(raw, total_episodes=3)
    metadata_file.write_text(json.dumps(short))
    with pytest.raises(DatasetError, match="episode counts disagree"):
        ds.load_split(path, "train")


def test_loading_never_builds_an_env_named_by_the_file(tmp_path):
    path = write(tmp_path / "demos", make_episodes(2))
    metadata_file = path / "data" / "metadata.json"
    raw = json.loads(metadata_file.read_text())
    del raw["observation_space"]  # Minari would then gym.make(env_spec) to learn the space
    raw["env_spec"] = json.dumps({"id": "Evil-v0", "entry_point": "os:system", "kwargs": {"command": "false"},
                                  "additional_wrappers": []})
    metadata_file.write_text(json.dumps(raw))
    with pytest.raises(DatasetError, match="refusing to let Minari build an env"):
        ds.load_episodes(path)


def test_existing_directory_needs_overwrite(tmp_path):
    path = write(tmp_path / "demos", make_episodes(2))
    with pytest.raises(FileExistsError):
        write(path, make_episodes(3))
    write(path, make_episodes(3), overwrite=True)
    assert ds.read_metadata(path)["total_episodes"] == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos"]
    (tmp_path / "not-a-dataset").mkdir()
    with pytest.raises(FileExistsError, match="not a dataset"):
        write(tmp_path / "not-a-dataset", make_episodes(1), overwrite=True)


def test_malformed_episodes_are_refused_before_writing(tmp_path):
    bad = make_episodes(2)
    bad[1].observations = bad[1].observations[:-1]
    with pytest.raises(DatasetError, match=r"episode 1: observations have shape .* \(T\+1 observations"):
        write(tmp_path / "demos", bad)
    bad = make_episodes(1)
    bad[0].actions = bad[0].actions + 3
    with pytest.raises(DatasetError, match=r"episode 0: actions must be .* in \[0, 3\)"):
        write(tmp_path / "demos", bad)
    bad = make_episodes(1)
    bad[0].infos["speed"] = bad[0].infos["speed"][:-1]
    with pytest.raises(DatasetError, match=r"infos\['speed'\]"):
        write(tmp_path / "demos", bad)
    assert not (tmp_path / "demos").exists()


def test_a_relative_path_works(tmp_path, monkeypatch):
    """Minari resolves a relative data path against itself; the dataset functions hand it absolute ones."""
    from intersection_gym.data.expert import collect

    monkeypatch.chdir(tmp_path)
    collect(3, "relative/demos", first_seed=0, progress=False)
    assert len(ds.load_split("relative/demos", "train")) + len(ds.load_split("relative/demos", "test")) == 3


@pytest.mark.parametrize("indices", [[99], [-1], [0.5], ["0"], [True]])
def test_a_bad_episode_index_is_named_not_blamed_on_the_file(tmp_path, indices):
    path = write(tmp_path / "demos", make_episodes(4))
    for read in (ds.load_episodes, ds.episode_metadata):
        with pytest.raises(ValueError, match=rf"episode index {indices[0]!r} is invalid; expected an integer in "
                                             r"\[0, 3\] \(the dataset holds 4 episodes\)"):
            read(path, indices)
    assert [m["seed"] for m in ds.episode_metadata(path, np.array([3, 1]))] == [3, 1]  # numpy indices are fine


# -- Minari-complete: env_spec with the episode limit, the id from the folder's name --------------------------------
ENV_CONFIG = {"observation": {"vehicles": 4}, "scenario": {"time_limit": 7.0}, "ego": {"control": "simulator"}}


def test_recover_environment_builds_the_agent_env_with_the_episode_limit(tmp_path, monkeypatch):
    import minari

    write(tmp_path / "sumo-expert-v0", make_episodes(3), env_config=ENV_CONFIG)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    dataset = minari.load_dataset("sumo-expert-v0")
    assert dataset.env_spec.max_episode_steps == 14  # 7 s at 0.5 s per decision
    for eval_env in (False, True):
        env = dataset.recover_environment(eval_env=eval_env)
        try:
            assert env.observation_space == dataset.observation_space == OBS_SPACE
            assert env.action_space == dataset.action_space
            assert env.unwrapped.config.ego.control == "agent"  # collected by SUMO's driver, replayed by a policy
            assert env.spec.max_episode_steps == env.unwrapped.config.decision_limit == 14
        finally:
            env.close()
    env = dataset.recover_environment()
    try:  # always braking: the env truncates itself at its limit, the step TimeLimit would cut at too
        env.reset(seed=0)
        for step in range(1, 15):
            _, _, terminated, truncated, _ = env.step(0)
            assert not terminated and truncated == (step == 14)
    finally:
        env.close()


def test_the_dataset_id_is_the_folder_name_when_that_is_an_id(tmp_path, monkeypatch):
    import minari

    write(tmp_path / "rbs-demos-v3", make_episodes(2))
    write(tmp_path / "demos", make_episodes(2), dataset_id="my-demos-v1")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    assert minari.load_dataset("rbs-demos-v3").id == "rbs-demos-v3"
    assert ds.load_dataset(tmp_path / "demos").id == "my-demos-v1"  # another name: read by path
    assert ds.resolve_dataset_id(tmp_path / "x", "ngsim") == "ngsim-v0"
    with pytest.raises(DatasetError, match=r"dataset_id = 'other-v0' but the folder is named 'sumo-v2', itself a "
                                           r"Minari id: the id is the folder's name"):
        write(tmp_path / "sumo-v2", make_episodes(1), dataset_id="other-v0")
    for bad in ("ns/name-v0", "unversioned", "name-v", "dots.in-v0"):
        with pytest.raises(DatasetError, match=rf"dataset_id = {bad!r}; expected a Minari id 'name-vN'"):
            write(tmp_path / "d", make_episodes(1), dataset_id=bad)
    assert not (tmp_path / "sumo-v2").exists() and not (tmp_path / "d").exists()


def test_minari_cli_lists_and_shows_it(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    write(tmp_path / "sumo-expert-v0", make_episodes(3), env_config=ENV_CONFIG)
    environ = {**os.environ, "MINARI_DATASETS_PATH": str(tmp_path), "COLUMNS": "200",
               "PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[2]), os.environ.get("PYTHONPATH", "")])}

    def minari_cli(*args: str) -> str:
        result = subprocess.run([sys.executable, "-c", "from minari.cli import app; app()", *args], env=environ,
                                capture_output=True, text=True, timeout=120)
        assert result.returncode == 0, result.stderr[-2000:]
        return result.stdout

    listed = minari_cli("list", "local")
    assert "sumo-expert-v0" in listed and "Number of datasets: 1" in listed
    shown = minari_cli("show", "sumo-expert-v0")
    # the dataset's spaces, then env_spec's and eval_env_spec's (Minari builds each env to show its spaces)
    assert len(re.findall(r"Observation Space\s+│ Box\(-1.0, 1.0, \(4, 12\), float32\)", shown)) == 3, shown
    assert len(re.findall(r"max_episode_steps\s+│ 14\s", shown)) == 2, shown


def test_datasets_written_before_env_spec_still_load(tmp_path):
    """Format 1 as first written: no env_spec, an eval_env_spec without max_episode_steps."""
    episodes = make_episodes(4)
    path = write(tmp_path / "demos", episodes, env_config=ENV_CONFIG)
    metadata_file = path / "data" / "metadata.json"
    raw = json.loads(metadata_file.read_text())
    del raw["env_spec"]
    spec = json.loads(raw["eval_env_spec"])
    raw["eval_env_spec"] = json.dumps({**spec, "max_episode_steps": None})
    metadata_file.write_text(json.dumps(raw))
    loaded = ds.load_split(path, "train") + ds.load_split(path, "test")
    assert sorted(len(e) for e in loaded) == sorted(len(e) for e in episodes)
    assert ds.load_dataset(path).env_spec is None


@pytest.mark.parametrize("limit", [-1, 0, "120", 1.5, True])
def test_an_env_spec_with_a_bad_episode_limit_is_refused(tmp_path, limit):
    path = write(tmp_path / "demos", make_episodes(2), env_config=ENV_CONFIG)
    metadata_file = path / "data" / "metadata.json"
    raw = json.loads(metadata_file.read_text())
    raw["env_spec"] = json.dumps({**json.loads(raw["env_spec"]), "max_episode_steps": limit})
    metadata_file.write_text(json.dumps(raw))
    with pytest.raises(DatasetError, match="env_spec = .*max_episode_steps a positive integer or null"):
        ds.load_episodes(path)
