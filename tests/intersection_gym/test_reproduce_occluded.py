"""The occluded experiment's pipeline at toy size (`occluded_quick`, as shipped): privileged demonstrations, DAgger
with a history, the context-length ablation on the same data, and model selection on fresh validation episodes."""

import json

import pytest
import torch

from intersection_gym.reproduce import load_preset
from intersection_gym.reproduce.__main__ import main
from intersection_gym.reproduce.pipeline import _write_selection, job_path
from intersection_gym.scenario_seeds import SELECTION_SEEDS, VALIDATION_SEEDS
from intersection_gym.training_callbacks import load_dqn
from sb3_gpt import HistoryReplayBuffer, load_checkpoint, read_checkpoint_config
from sb3_gpt.prior_q import PriorQNetwork


@pytest.fixture(scope="module")
def occluded_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("occluded") / "run"
    assert main(["--preset", "occluded_quick", "--out", str(out), "--no-progress"]) == 0
    return out


def test_the_occluded_quick_preset_runs_the_occluded_experiments_stages(occluded_run):
    preset = load_preset("occluded_quick")
    results = json.loads((occluded_run / "report" / "results.json").read_text())
    assert set(results["table2"]) == {"tes"}  # evaluate.splits: TES only
    tes = results["table2"]["tes"]
    assert "bc_no_attention" not in tes and not (occluded_run / "gpt_no_attention").exists()  # attention_ablation off
    assert set(tes) >= {"drl_gpt", "rbs", "occlusion_aware", "expert", "mlp", "bc", "bc_k1",
                        "drl_gpt_k1"}
    assert all(row["episodes"] == preset.evaluate.episodes for row in tes.values())
    # the ablation's GPTs: K = 4 with DAgger rounds run on one-step rollouts, K = 1 cloned on exactly its data
    long, short = (read_checkpoint_config(occluded_run / name) for name in ("gpt", "gpt_k1"))
    assert (long["gpt_config"].context_length, short["gpt_config"].context_length) == (4, 1)
    assert long["metadata"]["dagger_rounds"][0]["seeds"][1] - long["metadata"]["dagger_rounds"][0]["seeds"][0] == 2
    assert (short["metadata"]["dataset"], short["metadata"]["dagger_dataset"]) == ("demos", "gpt_dagger")
    model = load_dqn(occluded_run / "runs" / "drl_gpt_seed0" / "model.zip", device="cpu")
    # (K, N, F) observations stored one step each, with one-step targets: train.finetune's n_steps (1) over
    # train.common's (3)
    assert model.replay_buffer_class is HistoryReplayBuffer and model.replay_buffer_kwargs == {}
    assert model.huber_delta == preset.train.huber_delta == 10.0  # the DQfD run's TD loss, saved with it
    # fine-tuned regularised toward the clone, which the saved model carries, frozen and equal to the checkpoint's
    assert isinstance(model.q_net, PriorQNetwork) and model.policy.prior_temperature == 1.0
    assert model.policy.freeze_backbone
    gpt, _ = load_checkpoint(occluded_run / "gpt")
    assert torch.equal(model.q_net.prior_head.weight, gpt.action_head.weight)
    mlp = load_dqn(occluded_run / "runs" / "mlp_seed0" / "model.zip", device="cpu")
    assert not hasattr(mlp, "huber_delta") and mlp.n_steps == 3  # SB3's DQN, train.common's n-step returns
    for run in ("drl_gpt_seed0", "drl_gpt_k1_seed0", "mlp_seed0"):
        folder = occluded_run / "runs" / run
        selection = json.loads((folder / "selection.json").read_text())
        result = json.loads((folder / "result.json").read_text())
        steps = [c["step"] for c in selection["candidates"]]
        assert steps == result["selection_candidates"] and len(steps) == preset.evaluate.selection_candidates
        assert selection["seeds"] == [SELECTION_SEEDS.start, SELECTION_SEEDS.start + 2]
        assert not set(range(*selection["seeds"])) & set(range(VALIDATION_SEEDS.start, VALIDATION_SEEDS.start + 2))
        chosen = selection["chosen_step"]
        assert (folder / "model.zip").read_bytes() == (folder / f"model_step{chosen}.zip").read_bytes()
        assert result["evaluated_model"]["which"] == "selected" and result["evaluated_model"]["step"] == chosen
    text = (occluded_run / "report" / "report.md").read_text()
    for heading in ("## DRL-GPT against each method (TES)", "## Model selection", "## Table 3 analogue: ablation"):
        assert heading in text
    assert "hidden 1 s before" in text and "deciding from the full view of the world" in text
    assert "the KL divergence from the frozen clone's policy, charged at every step" in text  # n_steps = 1
    assert "regularised toward the clone" in text and "DQfD (" not in text
    assert "A toy-sized run" in text and "Scenario: `occluded`" in text


def test_selection_takes_the_highest_success_then_fewest_collisions_then_the_earliest(tmp_path):
    folder = tmp_path / "runs" / "drl_gpt_seed0"
    folder.mkdir(parents=True)
    outcomes = {0: ["success", "timeout", "success", "collision"],  # 2 successes, 1 collision
                10: ["success", "timeout", "success", "timeout"],  # 2 successes, no collision: chosen
                20: ["success", "timeout", "timeout", "timeout"],
                30: ["timeout", "timeout", "success", "success"]}  # as good as step 10, but later
    (folder / "result.json").write_text(json.dumps({"selection_candidates": list(outcomes),
                                                    "evaluated_model": {"which": "best", "step": 0}}))
    for step, episode_outcomes in outcomes.items():
        (folder / f"model_step{step}.zip").write_bytes(f"policy {step}".encode())
        path = job_path(tmp_path, ("select", folder.name, f"step{step}"))
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"records": [{"outcome": o} for o in episode_outcomes]}))
    selection = _write_selection(tmp_path, folder, (7, 8, 9, 10))
    assert selection["chosen_step"] == 10 and selection["runner_up_step"] == 30
    assert selection["success_margin_ci95"][0] < 0 < selection["success_margin_ci95"][1]
    assert (folder / "model.zip").read_bytes() == b"policy 10"
    assert json.loads((folder / "result.json").read_text())["evaluated_model"] == {
        "which": "selected", "step": 10, "validation_success": 0.5, "selection_episodes": 4}
