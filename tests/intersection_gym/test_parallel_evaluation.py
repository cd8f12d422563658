"""Evaluation spread over processes gives exactly the serial numbers, episode by episode."""

import gymnasium as gym
import pytest

from intersection_gym import ENV_ID
from intersection_gym.config import IntersectionConfig
from intersection_gym.evaluation import method_config
from intersection_gym.parallel_evaluation import DecisionMakerSpec, EvaluationJob, evaluate_jobs
from intersection_gym.scenario_seeds import TEST_SEEDS, TRAIN_SEEDS, TrainingScenarios

TIMING = ("predict_ms", "wall_time")


def without_timing(records):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in records]


def test_parallel_and_serial_evaluation_agree_exactly():
    seeds = tuple(range(TEST_SEEDS.start, TEST_SEEDS.start + 7))
    config = IntersectionConfig().to_dict()
    jobs = {"rbs": EvaluationJob(DecisionMakerSpec("baseline", name="rbs"), config, seeds),
            "expert": EvaluationJob(DecisionMakerSpec("baseline", name="expert"),
                                    method_config("expert", config).to_dict(), seeds[:4])}
    saved = {}
    serial = evaluate_jobs(jobs, workers=1, progress=False)
    parallel = evaluate_jobs(jobs, workers=2, chunk_size=2, progress=False,
                             on_done=lambda key, records: saved.setdefault(key, records))
    for key in jobs:
        assert [r["seed"] for r in parallel[key]] == list(jobs[key].seeds)  # back in seed order
        assert without_timing(parallel[key]) == without_timing(serial[key])
    assert saved == parallel  # each job handed over once, complete
    outcomes = {r["outcome"] for r in serial["rbs"]}
    assert outcomes <= {"success", "collision", "timeout"} and serial["rbs"][0]["trajectory"]


def test_bad_specs_and_settings_are_refused():
    with pytest.raises(ValueError, match="kind = 'ppo'"):
        DecisionMakerSpec("ppo", path="x")
    with pytest.raises(ValueError, match="needs a name"):
        DecisionMakerSpec("baseline", path="model.zip")
    with pytest.raises(ValueError, match="workers = 0"):
        evaluate_jobs({}, workers=0)


def test_training_scenarios_come_from_trs_and_follow_the_seed():
    env = TrainingScenarios(gym.make(ENV_ID))
    try:
        _, info = env.reset(seed=5)
        first = [info["scenario_seed"]] + [env.reset()[1]["scenario_seed"] for _ in range(3)]
        _, info = env.reset(seed=5)
        again = [info["scenario_seed"]] + [env.reset()[1]["scenario_seed"] for _ in range(3)]
    finally:
        env.close()
    assert first == again and len(set(first)) == 4
    assert all(s in TRAIN_SEEDS for s in first)


def test_an_evaluation_seeded_once_plays_successive_scenarios():
    """The learning curve's validation episodes are those of reset(seed=2,000,000 + k), as validation_study's."""
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from intersection_gym.evaluation import make_decision_maker
    from intersection_gym.scenario_seeds import VALIDATION_SEEDS, SuccessiveScenarios

    played = []

    class Played(gym.Wrapper):  # outermost: sees every reset's info as SB3's auto-reset makes it
        def reset(self, **kwargs):
            observation, info = self.env.reset(**kwargs)
            played.append((info.get("scenario_seed"), info["simulator_seed"]))
            return observation, info

    env = DummyVecEnv([lambda: Played(Monitor(SuccessiveScenarios(gym.make(ENV_ID, vehicles_per_hour=100))))])
    try:
        policy = make_decision_maker("rbs", IntersectionConfig.from_dict({"vehicles_per_hour": 100}))
        for _ in range(2):  # as SeededEvalCallback does before each evaluation
            env.seed(VALIDATION_SEEDS.start)
            evaluate_policy(policy, env, n_eval_episodes=3)
        reference = gym.make(ENV_ID, vehicles_per_hour=100)
        expected = [(s, reference.reset(seed=s)[1]["simulator_seed"]) for s in range(VALIDATION_SEEDS.start,
                                                                                    VALIDATION_SEEDS.start + 3)]
        reference.close()
    finally:
        env.close()
    # each evaluation: its 3 episodes, then the reset that ends the last one (the 4th scenario, never played out)
    assert played[:3] == expected and played[4:7] == expected
