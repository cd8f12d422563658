"""The pretraining study end to end at toy size, and its stage reuse."""

import json

from intersection_gym import pretraining_study

ARGS = ["--steps", "1200", "--seeds", "0", "--variants", "drl_gpt", "mlp", "--demo-episodes", "12",
        "--eval-every", "600", "--eval-episodes", "2", "--test-episodes", "3"]


def test_study_writes_its_report_and_reuses_finished_stages(tmp_path, capsys):
    out = tmp_path / "study"
    assert pretraining_study.main(["--out", str(out), *ARGS]) == 0
    results = json.loads((out / "results.json").read_text())
    assert set(results["variants"]) == {"drl_gpt", "mlp"}
    for variant in results["variants"].values():
        assert variant["eval_steps"] == [0, 600, 1200]
        assert len(variant["eval_success_mean"]) == 3 and 0 <= variant["eval_success_mean"][0] <= 1
    assert (out / "curves.png").stat().st_size > 0 and "| drl_gpt |" in (out / "report.md").read_text()
    model_time = (out / "runs" / "mlp_seed0" / "model.zip").stat().st_mtime
    assert pretraining_study.main(["--out", str(out), *ARGS]) == 0  # every stage is reused, nothing retrained
    assert (out / "runs" / "mlp_seed0" / "model.zip").stat().st_mtime == model_time
    assert json.loads((out / "results.json").read_text()) == results
