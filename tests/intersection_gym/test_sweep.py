"""The training stage as Ray Tune trials (local Ray): 2 grid points x 2 seeds, results in the report format."""

import csv
import json

import pytest

pytest.importorskip("ray.tune")

from intersection_gym.reproduce import PresetError, load_preset  # noqa: E402
from intersection_gym.reproduce.sweep import grid_points, main, parse_grid, with_point  # noqa: E402

TINY = ["demos.episodes=12", "train.steps=400", "train.eval_every=200", "train.checkpoint_every=200",
        "train.eval_episodes=2", "evaluate.episodes=3", "run.seeds=[0, 1]"]


def test_grid_parsing_and_points():
    grid = parse_grid(["train.finetune.learning_rate=[3e-5, 1e-4]", "train.common.gamma=[0.9, 0.99, 0.999]"])
    points = grid_points(grid)
    assert len(points) == 6 and points[0] == {"train.finetune.learning_rate": 3e-5, "train.common.gamma": 0.9}
    assert with_point(load_preset("quick"), points[-1]).train.common["gamma"] == 0.999
    with pytest.raises(PresetError, match="non-empty TOML list"):
        parse_grid(["train.steps=5"])
    with pytest.raises(PresetError, match="train.stepz"):
        with_point(load_preset("quick"), {"train.stepz": 5})


def test_a_sweep_of_two_points_by_two_seeds_on_local_ray(tmp_path):
    out = tmp_path / "sweep"
    args = ["--preset", "quick", "--out", str(out), "--no-progress",
            "--grid", "train.finetune.learning_rate=[3e-5, 1e-4]", *(f"--set={o}" for o in TINY)]
    assert main(args) == 0
    results = json.loads((out / "sweep" / "results.json").read_text())
    trials = results["trials"]
    assert sorted((t["point"], t["seed"]) for t in trials) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert {t["params"]["train.finetune.learning_rate"] for t in trials} == {3e-5, 1e-4}
    for trial in trials:
        assert trial["episodes"] == 3 and 0.0 <= trial["success_rate"] <= 1.0
        records = json.loads(open(trial["records"]).read())["records"]
        assert [r["seed"] for r in records] == [1_000_000, 1_000_001, 1_000_002]
    rows = results["rows"]
    assert set(rows) == {"train.finetune.learning_rate=3e-05", "train.finetune.learning_rate=0.0001"}
    assert all(row["seeds"] == 2 for row in rows.values())
    with open(out / "sweep" / "trials.csv") as handle:
        assert len(list(csv.DictReader(handle))) == 4
    assert "| train.finetune.learning_rate=0.0001 | 2 × 3 |" in (out / "sweep" / "report.md").read_text()
