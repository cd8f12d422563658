"""The evaluation: summary numbers on hand-made episode records, result files and the episode loop."""

import csv
import json
import math

import numpy as np
import pytest

from intersection_gym.actions import ACCELERATE, KEEP
from intersection_gym.evaluation import (
    TEST_SEEDS,
    TRAIN_SEEDS,
    TUNING_SEEDS,
    SimulatorDriverPolicy,
    difference_interval,
    evaluate_decision_maker,
    markdown_table,
    method_config,
    rate_interval,
    summarise,
    write_results,
)


def record(outcome, travel_time, sudden_brakes=0, min_gap=5.0, mean_gap=20.0, episode_return=1.0, **extra):
    return {"seed": 0, "outcome": outcome, "route": "left", "travel_time": travel_time, "decisions": 10,
            "episode_return": episode_return, "min_gap": min_gap, "mean_gap": mean_gap, "mean_speed": 5.0,
            "sudden_brakes": sudden_brakes, "max_deceleration": 3.0, **extra}


RECORDS = [
    record("success", 10.0, min_gap=2.0, predict_ms=[1.0, 2.0], wall_time=0.5),
    record("success", 14.0, sudden_brakes=2, min_gap=4.0, predict_ms=[3.0], wall_time=0.5),
    record("collision", 3.0, sudden_brakes=1, min_gap=0.0, episode_return=-10.0, predict_ms=[4.0], wall_time=0.5),
    record("timeout", 60.0, min_gap=math.inf, mean_gap=math.inf, predict_ms=[5.0], wall_time=0.5),
]


def test_summary_of_hand_made_records():
    s = summarise(RECORDS)
    assert s["episodes"] == 4
    assert (s["success_rate"], s["collision_rate"], s["timeout_rate"]) == (0.5, 0.25, 0.25)
    assert s["success_rate_se"] == pytest.approx(math.sqrt(0.25 / 4))
    assert s["travel_time_mean"] == 12.0 and s["travel_time_std"] == 2.0  # successful episodes only
    assert s["sudden_brakes"] == 3
    assert s["min_gap_mean"] == pytest.approx(2.0)  # (2 + 4 + 0) / 3: the empty-road episode has no gap
    assert s["episode_return_mean"] == pytest.approx(-7.0 / 4)
    assert s["predict_ms_p50"] == 3.0 and s["episodes_per_s"] == 2.0


def test_summary_edge_cases():
    s = summarise([record("collision", 2.0)])
    assert math.isnan(s["travel_time_mean"]) and s["collision_rate"] == 1.0 and "predict_ms_p50" not in s
    with pytest.raises(ValueError):
        summarise([])


def test_markdown_table_and_result_files(tmp_path):
    summaries = {"rbs": summarise(RECORDS)}
    table = markdown_table(summaries)
    assert table.splitlines()[0].startswith("| method |") and "| rbs | 4 | 50.0 ± 25.0 |" in table
    trajectories = [{**r, "trajectory": [[0.0, 0.0], [1.0, 2.0]]} for r in RECORDS]
    paths = write_results(tmp_path, {"rbs": trajectories}, summaries, {"command": "test"})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episodes.csv", "results.json", "summary.csv"]
    rows = list(csv.DictReader(paths[0].open()))
    assert len(rows) == 4 and rows[2]["outcome"] == "collision" and rows[0]["method"] == "rbs"
    payload = json.loads(paths[2].read_text())  # strict JSON: inf became null
    assert payload["episodes"]["rbs"][3]["min_gap"] is None
    assert payload["episodes"]["rbs"][0]["trajectory"] == [[0.0, 0.0], [1.0, 2.0]]
    assert list(csv.DictReader(paths[1].open()))[0]["method"] == "rbs"
    assert summarise(payload["episodes"]["rbs"]) == summaries["rbs"]  # records read back summarise the same


def test_markdown_table_shows_a_dash_where_there_is_nothing_to_average():
    table = markdown_table({"rbs": summarise([record("collision", 2.0, min_gap=math.inf, mean_gap=math.inf)])})
    assert "nan" not in table and "| 0.0 ± 0.0 | 100.0 ± 0.0 | 0.0 ± 0.0 | - | 0 | - |" in table


def test_seed_ranges_are_disjoint():
    assert TRAIN_SEEDS.stop <= TEST_SEEDS.start
    assert TUNING_SEEDS.start >= TRAIN_SEEDS.start and TUNING_SEEDS.stop <= TRAIN_SEEDS.stop
    assert len(TRAIN_SEEDS) * 3 == len(TEST_SEEDS) * 7


class Constant:
    def __init__(self, action):
        self.action = action
        self.starts = []

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.starts.append(bool(episode_start[0]))
        return np.int64(self.action), state


def test_episode_loop_records_trajectories_and_is_reproducible():
    policy = Constant(ACCELERATE)
    first = evaluate_decision_maker(policy, {"ego_route": "right"}, [5, 6], progress=False)
    again = evaluate_decision_maker(Constant(ACCELERATE), {"ego_route": "right"}, [5], progress=False)
    assert [r["seed"] for r in first] == [5, 6]
    for r in first:
        assert len(r["trajectory"]) == r["decisions"] + 1 == len(r["actions"]) + 1 == len(r["predict_ms"]) + 1
        assert r["route"] == "right" and set(r["actions"]) == {ACCELERATE}
    assert first[0]["trajectory"] == again[0]["trajectory"] and first[0]["outcome"] == again[0]["outcome"]
    assert policy.starts.count(True) == 2  # episode_start marks each episode's first decision


def test_expert_is_the_simulator_driving_the_ego():
    config = method_config("expert", {"ego_route": "straight"})
    assert config.ego.control == "simulator"
    records = evaluate_decision_maker(SimulatorDriverPolicy(config), config, [3], progress=False)
    assert records[0]["outcome"] == "success" and set(records[0]["actions"]) == {KEEP}


def test_the_old_name_sumo_driver_still_imports_with_a_deprecation_warning():
    import intersection_gym.evaluation as evaluation

    with pytest.warns(DeprecationWarning, match="SumoDriver is deprecated; use SimulatorDriverPolicy"):
        from intersection_gym.evaluation import SumoDriver
    assert SumoDriver is SimulatorDriverPolicy
    with pytest.raises(AttributeError, match="has no attribute 'SumoDriverr'"):
        evaluation.SumoDriverr  # noqa: B018


def test_a_commanded_minus_4_counts_as_a_sudden_brake_despite_rounding():
    """From 13 m/s at -4 m/s^2 per 0.5 s decision: six full decisions of -4 (realised as -4 +- 1e-15), then -2."""
    config = method_config("rbs", {"action": {"decelerate": -4.0}, "ego": {"initial_speed": 13.0},
                                   "vehicles_per_hour": 0})

    class AlwaysBrake:
        def predict(self, observation, state=None, episode_start=None, deterministic=True):
            return np.int64(0), state

    record_ = evaluate_decision_maker(AlwaysBrake(), config, [5], progress=False)[0]
    assert record_["outcome"] == "timeout" and record_["sudden_brakes"] == 6


def test_rate_and_difference_intervals_match_newcombes_published_values():
    # Newcombe, Statistics in Medicine 17 (1998): 81/263 -> Wilson 0.2553-0.3662 (Table I of the one-sample paper);
    # 56/70 - 48/80 -> hybrid score interval 0.0524-0.3339 (method 10, Table II of the two-sample paper)
    assert rate_interval(81, 263) == pytest.approx((0.2553, 0.3662), abs=1e-4)
    assert difference_interval(56, 70, 48, 80) == pytest.approx((0.0524, 0.3339), abs=1e-4)
    low, high = difference_interval(48, 80, 56, 70)  # swapping the rates mirrors the interval
    assert (low, high) == pytest.approx((-0.3339, -0.0524), abs=1e-4)
    low, high = difference_interval(0, 1000, 0, 1000)  # no events on either side: an interval around 0, not empty
    assert low < 0 < high
