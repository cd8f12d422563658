"""The simulator's driver (SUMO's) as the demonstrator: collection, labels, seeds, metadata, the CLI."""

from __future__ import annotations

import numpy as np
import pytest

from intersection_gym.actions import KEEP, discretise_acceleration
from intersection_gym.config import ConfigError, IntersectionConfig
from intersection_gym.data import collect as collect_cli
from intersection_gym.data.dataset import Episode, episode_metadata, load_episodes, load_split, read_metadata
from intersection_gym.data.expert import TEST_SEED_START, SimulatorDriverDemonstrator, collect, label_fit
from intersection_gym.observation import FEATURES


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("expert") / "demos"
    report = collect(5, out, first_seed=10, replay_episodes=2, progress=False, overrides={"ego_route": "left"})
    return out, report


def test_collects_successful_episodes_in_the_env_format(demos):
    out, report = demos
    assert report.episodes == 5 and report.outcomes["collision"] == 0
    assert report.seeds_tried == report.outcomes["success"] + report.outcomes["timeout"] + report.outcomes["error"]
    episodes = load_split(out, "train") + load_split(out, "test")
    assert len(episodes) == 5
    for episode in episodes:
        t = len(episode.actions)
        assert episode.observations.shape == (t + 1, 8, len(FEATURES))
        assert episode.observations.dtype == np.float32
        assert episode.terminations[-1] and episode.infos["is_success"][-1]
        assert set(episode.infos) >= {"speed", "acceleration", "position", "nearest_gap", "is_success", "time"}
        assert episode.infos["position"].shape == (t + 1, 2)
    assert {m["route"] for m in episode_metadata(out)} == {"left"}
    assert all(m["outcome"] == "success" for m in episode_metadata(out))


def test_labels_are_the_discretised_mean_acceleration(demos):
    out, _ = demos
    config = IntersectionConfig.from_dict(read_metadata(out)["env_config"])
    for episode in load_episodes(out):
        mean_accel = np.diff(episode.infos["speed"]) / config.simulation.decision_period
        np.testing.assert_array_equal(episode.actions, discretise_acceleration(mean_accel, config.action))


def test_metadata_says_how_the_data_was_made(demos):
    out, report = demos
    meta = read_metadata(out)
    assert meta["source"] == "sumo-expert"
    assert meta["env_config"]["ego"]["control"] == "simulator" and meta["env_config"]["scenario"]["ego_route"] == "left"
    assert meta["expert"]["name"] == "sumo-driver" and meta["expert"]["privileged"]
    assert meta["seeds"]["first"] == 10 and meta["seeds"]["test_start"] == TEST_SEED_START
    assert meta["split"]["unit"] == "seed"
    assert meta["figures"]["rates"]["success"] == report.rates["success"]
    assert [m["seed"] for m in episode_metadata(out)][:1] == [10]
    assert report.label_fit["steps"] == sum(len(e.actions) for e in load_episodes(out))
    assert report.replay["episodes"] == 2 and sum(report.replay["outcomes"].values()) == 2


def test_failures_are_dropped_unless_kept(tmp_path):
    too_short = {"scenario": {"time_limit": 2.0}}  # no route can be driven in 2 s: every episode times out
    with pytest.raises(RuntimeError, match="only 0 of 1 episodes kept after 2 seeds"):
        collect(1, None, config=too_short, max_seeds=2, progress=False)
    report = collect(2, tmp_path / "failures", config=too_short, keep_failures=True, progress=False)
    assert report.outcomes["timeout"] == 2 and report.episodes == 2
    assert all(e.truncations[-1] for e in load_episodes(tmp_path / "failures"))
    assert read_metadata(tmp_path / "failures")["seeds"]["failed"] == {"0": "timeout", "1": "timeout"}


def test_test_seeds_are_refused(tmp_path):
    with pytest.raises(ValueError, match="test .*seed"):
        collect(1, tmp_path / "x", first_seed=TEST_SEED_START, progress=False)
    assert not (tmp_path / "x").exists()


def test_expert_config_rules():
    with pytest.raises(ConfigError, match="ego.control='simulator'"):
        SimulatorDriverDemonstrator(ego={"control": "agent"})
    with pytest.raises(ConfigError, match="history_length"):
        SimulatorDriverDemonstrator(history_length=4)
    expert = SimulatorDriverDemonstrator(traffic={"vehicles_per_hour": 300})
    assert expert.config.ego.control == "simulator" and expert.config.traffic.vehicles_per_hour["north"] == 300
    action, state = expert.predict(np.zeros((8, 12), dtype=np.float32))
    assert int(action) == KEEP and state is None


def test_the_old_name_sumo_expert_still_imports_with_a_deprecation_warning():
    with pytest.warns(DeprecationWarning, match="SumoExpert is deprecated; use SimulatorDriverDemonstrator"):
        from intersection_gym.data.expert import SumoExpert
    assert SumoExpert is SimulatorDriverDemonstrator


def test_label_fit_measures_distance_to_the_commands():
    config = IntersectionConfig()
    # 0.5 s steps: +3 m/s^2 labelled accelerate (command +2: 1.0 away), 0 keep, -3 and -3 decelerate (exact), then
    # "decelerate" at standstill, which realises 0 as the agent's clipped command would (exact).
    speeds = np.array([1.5, 3.0, 3.0, 1.5, 0.0, 0.0])
    episode = Episode(observations=np.zeros((6, 8, 12), np.float32), actions=np.array([2, 1, 0, 0, 0]),
                      rewards=np.zeros(5), terminations=np.zeros(5, bool), truncations=np.zeros(5, bool),
                      infos={"speed": speeds, "is_success": np.zeros(6, bool)})
    fit = label_fit([episode], config)
    assert fit["steps"] == 5 and fit["far_fraction"] == pytest.approx(0.2)
    assert fit["mean_abs_residual"] == pytest.approx(0.2)
    assert fit["per_label"]["accelerate"]["far_fraction"] == 1.0


def test_cli(tmp_path, capsys):
    code = collect_cli.main(["--episodes", "2", "--out", str(tmp_path / "cli"), "--replay", "0", "--no-progress",
                             "--set", "traffic.vehicles_per_hour=100", "--set", "ego_route=right"])
    assert code == 0
    printed = capsys.readouterr().out
    assert "success 1.000" in printed and "travel time" in printed
    assert "minari id: sumo-expert-v0; the folder 'cli' is not named by it" in printed
    meta = read_metadata(tmp_path / "cli")
    assert meta["env_config"]["traffic"]["vehicles_per_hour"]["east"] == 100.0
    assert meta["command"].startswith("python -m intersection_gym.data.collect --episodes 2")
    assert collect_cli.parse_overrides(["a.b=1", "c=x", 'd={"e": 2}']) == {"a": {"b": 1}, "c": "x", "d": {"e": 2}}


def test_expert_brakes_within_the_limits_it_is_given():
    """``ego.max_decel`` and ``ego.emergency_decel`` bound how hard SUMO's driver brakes (its vType's decel and
    emergencyDecel): within the agent's -3 m/s^2 command when both are 3, harder with the defaults (4.5 / 9)."""
    from intersection_gym.backends.sumo_demand import routes_xml

    limited = {"ego": {"max_decel": 3.0, "emergency_decel": 3.0}}
    assert 'decel="3.0" emergencyDecel="3.0"' in routes_xml(IntersectionConfig().updated(limited))
    hardest = {}
    for name, config in (("default", None), ("limited", limited)):
        expert = SimulatorDriverDemonstrator(config)
        env = expert.make_env()
        try:
            hardest[name] = max(expert.demonstrate(env, seed)[1]["max_deceleration"] for seed in range(4))
        finally:
            env.close()
    assert hardest["limited"] <= 3.0 + 1e-6 < hardest["default"], hardest


def test_record_episode_stores_a_decision_makers_own_actions(tmp_path):
    """Any decision-maker acting through the agent's actions can demonstrate: the labels are the actions it took,
    and replaying them from the same seed gives the same observations (nothing is lost in the recording)."""
    import gymnasium as gym

    from intersection_gym import ENV_ID
    from intersection_gym.data.dataset import write_dataset
    from intersection_gym.data.expert import record_episode
    from intersection_gym.evaluation import make_decision_maker

    config = IntersectionConfig()
    policy = make_decision_maker("rbs", config)
    env = gym.make(ENV_ID, config=config)
    try:
        taken = []

        def act(obs, first):
            action = int(policy.predict(obs, episode_start=np.array([first]), deterministic=True)[0])
            taken.append(action)
            return action

        episode, summary = record_episode(env, 7, act)
        assert episode.actions.tolist() == taken and summary["outcome"] == "success"
        recorded = iter(list(taken))
        replayed, _ = record_episode(env, 7, lambda obs, first: next(recorded))
        np.testing.assert_array_equal(replayed.observations, episode.observations)
    finally:
        env.close()
    path = write_dataset(tmp_path / "rbs", [episode], source="sumo-expert", observation_space=env.observation_space,
                         action_space=env.action_space, split_unit="seed")
    assert load_episodes(path)[0].actions.tolist() == taken
