"""``intersection-gym evaluate`` (evaluation_cli): its result files, options and trained agents beside the
baselines; and evaluation's modules import in one direction only."""

import ast
import json
from pathlib import Path

import pytest

import intersection_gym
from intersection_gym.evaluation import evaluate_decision_maker, method_config
from intersection_gym.evaluation_cli import main
from intersection_gym.scenario_seeds import TUNING_SEEDS


def test_cli_writes_results(tmp_path, capsys):
    assert main(["--methods", "rbs", "expert", "--episodes", "2", "--first-seed", str(TUNING_SEEDS.start),
                 "--out", str(tmp_path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "| rbs | 2 |" in out and "| expert | 2 |" in out
    payload = json.loads((tmp_path / "results.json").read_text())
    assert payload["meta"]["seeds"] == [TUNING_SEEDS.start, TUNING_SEEDS.start + 2]
    assert len(payload["episodes"]["rbs"]) == 2
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob(".*"))


def test_cli_backend_option_reaches_the_env_config(tmp_path, capsys):
    assert main(["--backend", "highway", "--methods", "rbs", "--episodes", "1", "--first-seed",
                 str(TUNING_SEEDS.start), "--out", str(tmp_path), "--no-progress"]) == 0
    assert "| rbs | 1 |" in capsys.readouterr().out
    payload = json.loads((tmp_path / "results.json").read_text())
    assert payload["meta"]["config"]["simulation"]["backend"] == "highway"


def test_cli_evaluates_trained_agents_beside_the_baselines(tmp_path, capsys):
    """--model: an sb3_gpt checkpoint (its env gets the GPT's history) and an SB3 zip, on the same seeds."""
    import gymnasium as gym
    from stable_baselines3 import DQN

    from intersection_gym import ENV_ID
    from sb3_gpt import GPT, ClonedPolicy, GPTConfig, save_checkpoint

    env = gym.make(ENV_ID, history_length=2)
    gpt = GPT(GPTConfig(n_entities=8, n_features=12, n_actions=3, context_length=2, d_model=16, n_heads=2))
    save_checkpoint(gpt, tmp_path / "gpt", env.observation_space, env.action_space)
    env.close()
    env = gym.make(ENV_ID)
    (tmp_path / "agents").mkdir()
    DQN("MlpPolicy", env, seed=0).save(tmp_path / "agents" / "model.zip")
    env.close()
    seeds = ["--episodes", "2", "--first-seed", str(TUNING_SEEDS.start)]
    assert main(["--methods", "--model", str(tmp_path / "gpt"), "--model", str(tmp_path / "agents" / "model.zip"),
                 *seeds, "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    captured = capsys.readouterr()
    assert "| gpt | 2 |" in captured.out
    # neither records the scenario it was trained on: the command says so, and which it used
    assert (f"note: {tmp_path / 'gpt'}, {tmp_path / 'agents' / 'model.zip'} record no scenario; evaluating on "
            "'default' (pass --scenario to choose)") in captured.err
    payload = json.loads((tmp_path / "out" / "results.json").read_text())
    assert list(payload["episodes"]) == ["gpt", "agents/model"]
    # results.json says the scenario was a fallback, not a choice (a reader of the file sees no stderr)
    assert payload["meta"]["scenario"] == "default"
    assert payload["meta"]["scenario_source"] == "the default: --scenario not given and no model records one"
    config = method_config("rbs", {"history_length": 2})
    direct = evaluate_decision_maker(ClonedPolicy(gpt), config, range(TUNING_SEEDS.start, TUNING_SEEDS.start + 2),
                                     progress=False)
    assert [r["actions"] for r in payload["episodes"]["gpt"]] == [r["actions"] for r in direct]
    with pytest.raises(SystemExit):
        main(["--methods", "--model", str(tmp_path / "missing.zip"), *seeds])
    assert f"--model {tmp_path / 'missing.zip'}: no such file or directory" in capsys.readouterr().err
    (tmp_path / "notes.txt").write_text("not a model")
    with pytest.raises(SystemExit):
        main(["--methods", "--model", str(tmp_path / "notes.txt"), *seeds])
    assert f"--model {tmp_path / 'notes.txt'}: expected an SB3 model .zip" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--methods", *seeds])
    assert "nothing to evaluate: give --methods or --model" in capsys.readouterr().err


def _imported_modules(module: str) -> set[str]:
    """The ``intersection_gym`` modules a module's source imports anywhere (top level or inside functions)."""
    path = Path(intersection_gym.__file__).parent / f"{module.split('.', 1)[1].replace('.', '/')}.py"
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
    return {name for name in names if name.startswith("intersection_gym.")}


def test_evaluation_modules_import_in_one_direction():
    """cli -> parallel_evaluation -> evaluation, never back: evaluation knows neither of the others."""
    assert "intersection_gym.evaluation" in _imported_modules("intersection_gym.parallel_evaluation")
    assert not {"intersection_gym.parallel_evaluation", "intersection_gym.evaluation_cli"} & _imported_modules(
        "intersection_gym.evaluation")
    assert "intersection_gym.evaluation_cli" not in _imported_modules("intersection_gym.parallel_evaluation")
