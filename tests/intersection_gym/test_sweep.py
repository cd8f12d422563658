"""The training stage as Ray Tune trials (local Ray): 2 grid points x 2 seeds, results in the report format."""

import csv
import json

import pytest

pytest.importorskip("ray.tune")

from intersection_gym.reproduce import PresetError, load_preset  # noqa: E402
from intersection_gym.reproduce.sweep import check_grid, grid_points, main, parse_grid, with_point  # noqa: E402
from tests.intersection_gym.conftest import copy_pretraining_stages  # noqa: E402

# the quick preset's demonstrations and pretraining (those of the quick_run fixture, copied), small trials
TINY = ["train.steps=400", "train.eval_every=200", "train.checkpoint_every=200", "train.eval_episodes=2",
        "evaluate.episodes=3", "run.seeds=[0, 1]"]


def test_grid_parsing_and_points():
    grid = parse_grid(["train.finetune.learning_rate=[3e-5, 1e-4]", "train.common.gamma=[0.9, 0.99, 0.999]"])
    points = grid_points(grid)
    assert len(points) == 6 and points[0] == {"train.finetune.learning_rate": 3e-5, "train.common.gamma": 0.9}
    assert with_point(load_preset("quick"), points[-1]).train.common["gamma"] == 0.999
    with pytest.raises(PresetError, match="non-empty TOML list"):
        parse_grid(["train.steps=5"])
    with pytest.raises(PresetError, match="train.stepz"):
        with_point(load_preset("quick"), {"train.stepz": 5})


def test_a_sweep_of_two_points_by_two_seeds_on_local_ray(quick_run, tmp_path):
    out = tmp_path / "sweep"
    copy_pretraining_stages(quick_run, out)  # the driver's stages, as a reproduction into --out made them
    made = (out / "gpt" / "model.safetensors").stat().st_mtime_ns
    args = ["--preset", "quick", "--out", str(out), "--no-progress",
            "--grid", "train.finetune.learning_rate=[3e-5, 1e-4]", *(f"--set={o}" for o in TINY)]
    try:
        assert main(args) == 0
    finally:  # the local Ray that sweep() started in this process (it leaves it running, like ray.init)
        import ray

        ray.shutdown()
    assert (out / "gpt" / "model.safetensors").stat().st_mtime_ns == made  # reused, not made again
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


@pytest.mark.parametrize(("grid", "message"), [
    # made once by the driver from the base preset: rows labelled 1 and 5 would be trained identically
    ("pretrain.epochs=[1, 5]", r"--grid key 'pretrain.epochs' .*allowed: keys of \[train\] .* and evaluate.model"),
    ("demos.episodes=[10, 20]", r"--grid key 'demos.episodes' "),
    ("env.traffic.vehicles_per_hour=[100.0, 200.0]", r"--grid key 'env.traffic.vehicles_per_hour' "),
    ("evaluate.episodes=[2, 3]", r"--grid key 'evaluate.episodes' "),
    ("run.seeds=[[0], [1]]", r"--grid key 'run.seeds' "),
    ("train.variants=[['drl_gpt'], ['drl_gpt', 'mlp']]", r"--grid key 'train.variants' .*--variant"),
    # one point folder for two rows
    ("train.finetune.learning_rate=[1e-4, 1e-4]", r"--grid 'train.finetune.learning_rate' repeats \[0.0001\]"),
])
def test_grid_keys_the_trials_do_not_use_and_repeated_values_are_refused(grid, message):
    with pytest.raises(PresetError, match=message):
        check_grid(load_preset("quick"), parse_grid([grid]))


@pytest.mark.parametrize(("variant", "grid"), [
    ("drl_gpt", "train.scratch.learning_rate=[1e-4, 3e-4]"), ("mlp", "train.finetune.learning_rate=[1e-4, 3e-4]"),
    ("gpt_scratch", "train.margin_weight=[0.0, 1.0]")])
def test_grid_keys_the_swept_variant_does_not_read_are_refused(variant, grid):
    with pytest.raises(PresetError, match=f"cannot be swept with --variant {variant}: its runs do not read"):
        check_grid(load_preset("quick"), parse_grid([grid]), variant)
    assert len(check_grid(load_preset("quick"), parse_grid(["train.common.gamma=[0.9, 0.99]"]), variant)) == 2


def test_the_grid_keys_the_trials_use_are_accepted():
    grid = parse_grid(["train.steps=[400, 800]", "train.margin_weight=[0.0, 1.0]", "evaluate.model=['best', 'last']",
                       "train.finetune.policy_kwargs=[{ q_init_scale = 0.5 }, { q_init_scale = 1.0 }]"])
    assert len(check_grid(load_preset("quick"), grid)) == 16


def test_a_key_given_twice_in_the_grid_is_refused():
    with pytest.raises(PresetError, match=r"--grid key 'train.steps' is given twice"):
        parse_grid(["train.steps=[400]", "train.steps=[800]"])


def test_a_point_that_goes_below_a_value_names_the_key():
    with pytest.raises(PresetError, match=r"grid key 'train.steps.x': train.steps = 1200 is not a table"):
        with_point(load_preset("quick"), {"train.steps.x": 1})
    with pytest.raises(PresetError, match=r"grid key 'train..steps' is not of the form section.key"):
        with_point(load_preset("quick"), {"train..steps": 1})


@pytest.mark.parametrize("grid", ["train.steps.x=[1, 2]", "pretrain.epochs=[1, 5]",
                                  "train.finetune.learning_rate=[1e-4, 1e-4]", "train.common.gamma=[0.9, 2.0]"])
def test_the_command_reports_a_bad_grid_as_a_usage_error_before_anything_runs(tmp_path, capsys, grid):
    with pytest.raises(SystemExit) as exited:
        main(["--preset", "quick", "--out", str(tmp_path / "sweep"), "--grid", grid], prog="intersection-gym sweep")
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert "intersection-gym sweep: error:" in err and "Traceback" not in err
    assert not (tmp_path / "sweep").exists()  # refused before the output folder or any stage
