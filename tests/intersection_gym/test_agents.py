"""The registry of shipped agents: export from a run folder -> load -> the same policy, the same episodes.

The run folder is made here, small: a tiny DQN(MlpPolicy), a DQN(GPTQPolicy) on a 2-step history from a tiny GPT
checkpoint, that checkpoint as the clone ``bc``, each evaluated on 3 TES seeds, with the files a finished
``intersection-gym reproduce`` run has (preset.json, runs/, eval/tes/, report/results.json).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from intersection_gym import ENV_ID, agents
from intersection_gym.agents import cards, registry
from intersection_gym.agents.export import export_agent
from intersection_gym.agents.registry import AgentError
from intersection_gym.evaluation import evaluate_decision_maker
from intersection_gym.evaluation_cli import main as evaluate_main
from intersection_gym.reproduce.metrics import over_seeds, run_metrics
from intersection_gym.reproduce.preset import load_preset
from intersection_gym.scenario_seeds import TEST_SEEDS

COMMIT = "0123abc"
TES = [TEST_SEEDS.start + k for k in range(3)]
# drl_gpt_seed1: fine-tuned regularised toward its clone (sb3_gpt.prior_q), whose frozen prior the agent carries
EXPORTS = {"mlp_seed0": "mlp-test", "drl_gpt_seed0": "drl_gpt-test", "drl_gpt_seed1": "drl_gpt-prior-test",
           "bc": "bc-test"}


@pytest.fixture(scope="module", autouse=True)
def _one_torch_thread():
    """One torch thread, as the reproduction runs policies: batch-1 inference of a small GPT on two threads of a busy
    machine took 300 ms a call here instead of 5."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _observations(shape: tuple[int, ...], n: int = 64) -> np.ndarray:
    """Observations that look like the env's (presence 0 or 1 in column 0, features in [-1, 1])."""
    rng = np.random.default_rng(1)
    obs = rng.uniform(-1.0, 1.0, size=(n, *shape)).astype(np.float32)
    obs[..., 0] = rng.integers(0, 2, size=obs[..., 0].shape)
    return obs


def _save_job(run: Path, method: str, config: dict, records: list[dict]) -> None:
    path = run / "eval" / "tes" / f"{method}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"method": method, "group": "eval", "split_or_setting": "tes", "config": config,
                                "records": records}))


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory) -> Path:
    """A finished-looking reproduction run of the quick preset at K = 2, with untrained (random) policies."""
    import torch
    from stable_baselines3 import DQN

    from intersection_gym.reproduce.pipeline import _gpt_config
    from sb3_gpt import GPT, ClonedPolicy, gpt_policy_kwargs, load_checkpoint, save_checkpoint

    run = tmp_path_factory.mktemp("run")
    # short episodes (20 s, not 60 s): fast, and an env the default scenario alone does not rebuild
    preset = load_preset("quick", ["pretrain.context_length=2", "pretrain.d_model=16", "env.scenario.time_limit=20.0",
                                   "run.seeds=[0, 1]"])
    (run / "preset.json").write_text(json.dumps(preset.to_dict()))
    gpt_config, _, act_space = _gpt_config(preset, 2, vehicle_attention=True)
    config2 = preset.env_config(observation={"history_length": 2})
    config1 = preset.env_config(observation={"history_length": 1})
    env2, env1 = gym.make(ENV_ID, config=config2), gym.make(ENV_ID, config=config1)
    try:
        save_checkpoint(GPT(gpt_config), run / "gpt", env2.observation_space, act_space,
                        metadata={"dataset": "demos", "history": [{"val_accuracy": 0.5}, {"val_accuracy": 0.75}],
                                  "dagger_rounds": 1})
        gpt_dqn = DQN("GPTQPolicy", env2, seed=0, buffer_size=500, device="cpu",
                      policy_kwargs=gpt_policy_kwargs(run / "gpt", q_init_scale=0.5))
        prior_dqn = DQN("GPTQPolicy", env2, seed=0, buffer_size=500, device="cpu",
                        policy_kwargs=gpt_policy_kwargs(run / "gpt", prior_temperature=0.3, backbone_lr_scale=0.1))
        mlp = DQN("MlpPolicy", env1, seed=0, buffer_size=500, device="cpu")
    finally:
        env2.close()
        env1.close()
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():  # the online networks move away from their targets (and DRL-GPT from its clone)
        for model in (gpt_dqn, prior_dqn, mlp):
            for parameter in model.policy.q_net.parameters():
                parameter.add_(0.3 * torch.randn(parameter.shape, generator=generator))
    for method, model in (("drl_gpt_seed0", gpt_dqn), ("drl_gpt_seed1", prior_dqn), ("mlp_seed0", mlp)):
        folder = run / "runs" / method
        folder.mkdir(parents=True)
        model.save(folder / "model.zip")
    results = {"variant": "mlp", "seed": 0, "steps": 1200, "eval_steps": [0, 400, 800, 1200],
               "eval_seeds": [2_000_000, 2_000_004], "eval_success": [0.0, 0.25, 0.25, 0.5],
               "evaluated_model": {"which": "last", "step": 1200, "validation_success": 0.5}}
    (run / "runs" / "mlp_seed0" / "result.json").write_text(json.dumps(results))
    selected = {**results, "variant": "drl_gpt", "selection_candidates": [400, 800],
                "evaluated_model": {"which": "selected", "step": 800, "validation_success": 0.6,
                                    "selection_episodes": 5}}
    for seed in (0, 1):
        (run / "runs" / f"drl_gpt_seed{seed}" / "result.json").write_text(json.dumps({**selected, "seed": seed}))
        (run / "runs" / f"drl_gpt_seed{seed}" / "selection.json").write_text(json.dumps({
            "seeds": [2_050_000, 2_050_004], "chosen_step": 800, "runner_up_step": 400,
            "candidates": [{"step": 400, "episodes": 5, "successes": 2, "collisions": 0, "success_ci95": [0.1, 0.8]},
                           {"step": 800, "episodes": 5, "successes": 3, "collisions": 0,
                            "success_ci95": [0.2, 0.9]}]}))

    table = {}
    clone = ClonedPolicy(load_checkpoint(run / "gpt")[0])
    for method, policy, config in (("mlp_seed0", mlp, config1), ("drl_gpt_seed0", gpt_dqn, config2),
                                   ("drl_gpt_seed1", prior_dqn, config2), ("bc", clone, config2)):
        records = evaluate_decision_maker(policy, config, TES, progress=False)
        _save_job(run, method, config.to_dict(), records)
        table[method.removesuffix("_seed0")] = over_seeds([run_metrics(records)])
    report = run / "report"
    report.mkdir()
    (report / "results.json").write_text(json.dumps({
        "meta": {"command": "intersection-gym reproduce --preset quick --out runs/quick", "date": "2026-12-20"},
        "table2": {"tes": table},
        "pretraining": {"gpt": {"val_accuracy": 0.75, "epochs": 2, "dagger_rounds": 1}}}))
    return run


@pytest.fixture(scope="module")
def exported(run_folder, tmp_path_factory) -> Path:
    """The run's three policies exported into a registry folder of their own."""
    root = tmp_path_factory.mktemp("registry")
    for method, name in EXPORTS.items():
        export_agent(run_folder, method, name, registry_dir=root, commit=COMMIT, verify_episodes=0)
    return root


def test_export_then_load_gives_the_original_greedy_actions(run_folder, exported):
    from stable_baselines3 import DQN

    from intersection_gym.training_callbacks import load_dqn
    from sb3_gpt import ClonedPolicy, GPTQPolicy, load_checkpoint
    from sb3_gpt.prior_q import PriorQNetwork

    assert agents.names(exported) == sorted(EXPORTS.values())
    for method, name in EXPORTS.items():
        agent = agents.load(name, registry=exported)
        if method == "bc":
            assert isinstance(agent, ClonedPolicy)
            original = ClonedPolicy(load_checkpoint(run_folder / "gpt")[0], agent.observation_space)
        else:
            assert isinstance(agent, DQN)
            assert isinstance(agent.policy, GPTQPolicy) == method.startswith("drl_gpt")
            assert isinstance(agent.q_net, PriorQNetwork) == (method == "drl_gpt_seed1")
            original = load_dqn(run_folder / "runs" / method / "model.zip", device="cpu")
        observations = _observations(agent.observation_space.shape)
        actions, _ = agent.predict(observations, deterministic=True)
        expected, _ = original.predict(observations, deterministic=True)
        assert len(set(expected.tolist())) > 1, f"{method}: a constant policy would not test the weights"
        np.testing.assert_array_equal(actions, expected, err_msg=method)
        if method != "bc":  # the target network starts as the online one
            for online, target in zip(agent.policy.q_net.parameters(), agent.policy.q_net_target.parameters()):
                assert np.array_equal(online.detach().numpy(), target.detach().numpy())


def test_the_onnx_graph_chooses_the_agents_actions(exported):
    onnxruntime = pytest.importorskip("onnxruntime")
    for name in EXPORTS.values():
        agent = agents.load(name, registry=exported)
        session = onnxruntime.InferenceSession(str(agents.folder(name, exported) / registry.ONNX),
                                               providers=["CPUExecutionProvider"])
        observations = _observations(agent.observation_space.shape, n=32)
        (q_values,) = session.run(["q_values"], {"observation": observations})
        np.testing.assert_array_equal(q_values.argmax(-1), agent.predict(observations, deterministic=True)[0],
                                      err_msg=name)


def test_a_loaded_agent_replays_its_recorded_episodes(run_folder, exported):
    for method, name in EXPORTS.items():
        recorded = agents.recorded_outcomes(agents.folder(name, exported))
        assert [r["seed"] for r in recorded] == TES
        config = agents.env_overrides(name, exported)
        replayed = evaluate_decision_maker(agents.load(name, registry=exported), config, TES, progress=False)
        assert [{k: r[k] for k in ("seed", "outcome", "travel_time", "decisions")} for r in replayed] == recorded
        run_records = json.loads((run_folder / "eval" / "tes" / f"{method}.json").read_text())["records"]
        assert [r["actions"] for r in replayed] == [r["actions"] for r in run_records], name


def test_evaluate_command_takes_an_agent_and_a_scenario(exported, tmp_path, capsys):
    folder = agents.folder("drl_gpt-test", exported)
    recorded = agents.recorded_outcomes(folder)
    assert evaluate_main(["--methods", "--model", str(folder), "--episodes", "3", "--out", str(tmp_path),
                          "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "| drl_gpt-test | 3 |" in out and "drl_gpt-test: evaluated on the env it was trained on" in out
    payload = json.loads((tmp_path / "results.json").read_text())
    assert payload["meta"]["scenario"] == "default"  # the scenario the agent was trained on, with its time limit
    assert payload["meta"]["config"]["scenario"]["time_limit"] == 20.0
    episodes = payload["episodes"]["drl_gpt-test"]
    assert [(r["seed"], r["outcome"], r["travel_time"]) for r in episodes] == \
        [(r["seed"], r["outcome"], r["travel_time"]) for r in recorded]
    # the same agent on another scenario (a scenario file: occluded, in 20 s episodes): its observation and action
    # settings, the scenario's traffic and view
    scenario = tmp_path / "short_occluded.toml"
    scenario.write_text('base = "occluded"\n[scenario]\ntime_limit = 20.0\n')
    assert evaluate_main(["--methods", "--model", str(folder), "--scenario", str(scenario), "--episodes", "1",
                          "--out", str(tmp_path / "occluded"), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "drl_gpt-test: transfer: trained on scenario 'default'; this env differs in" in out
    config = json.loads((tmp_path / "occluded" / "results.json").read_text())["meta"]["config"]
    assert config["observation"]["perception_range"] == 50.0


def test_a_shipped_agents_name_that_does_not_exist_is_a_usage_error(capsys):
    with pytest.raises(SystemExit):
        evaluate_main(["--methods", "--model", "no-such-agent", "--episodes", "1"])
    assert "--model no-such-agent: no such file or directory, and no shipped agent of that name" in \
        capsys.readouterr().err


def test_loading_into_an_env_of_other_spaces_is_refused_naming_both_shapes(exported):
    class Spaces:  # what load reads of an env
        def __init__(self, observation: spaces.Space, action: spaces.Space) -> None:
            self.observation_space, self.action_space = observation, action

    box = spaces.Box(-1.0, 1.0, (3, 8, 12), np.float32)
    with pytest.raises(AgentError, match=r"observes Box\(2, 8, 12\).*gives Box\(3, 8, 12\)"):
        agents.load("drl_gpt-test", Spaces(box, spaces.Discrete(3)), registry=exported)
    box = spaces.Box(-1.0, 1.0, (2, 8, 12), np.float32)
    with pytest.raises(AgentError, match=r"Discrete\(3\) actions, but the env has Discrete\(4\)"):
        agents.load("bc-test", Spaces(box, spaces.Discrete(4)), registry=exported)
    with pytest.raises(AgentError, match=r"observes Box\(8, 12\).*gives Box\(2, 8, 12\)"):
        agents.load("mlp-test", Spaces(box, spaces.Discrete(3)), registry=exported)


def test_a_loaded_dqn_agent_fine_tunes_in_its_env(exported):
    from sb3_gpt import NStepHistoryReplayBuffer

    env = gym.make(ENV_ID, config=agents.env_overrides("drl_gpt-test", exported))
    try:
        model = agents.load("drl_gpt-test", env, registry=exported, learning_starts=8, buffer_size=64,
                            train_freq=4, seed=0)
        assert isinstance(model.replay_buffer, NStepHistoryReplayBuffer)  # K = 2 stores each step once, as trained
        # the recorded recipe (the quick preset's fine-tuning), its 3-step returns in the history buffer
        assert model.learning_rate == 3e-4 and model.replay_buffer_kwargs["n_steps"] == 3
        before = [p.detach().clone() for p in model.policy.q_net.parameters()]
        model.learn(24)
        assert any(not np.array_equal(a.numpy(), b.detach().numpy())
                   for a, b in zip(before, model.policy.q_net.parameters()))
    finally:
        env.close()


def test_the_registry_lists_only_complete_agents(exported, tmp_path):
    root = tmp_path / "registry"
    shutil.copytree(exported, root)
    (root / "mlp-test" / registry.ONNX).unlink()
    shutil.copytree(root / "bc-test", root / ".bc-test.partial-1234")  # a staging folder is never an agent
    (root / "notes").mkdir()
    assert agents.names(root) == ["bc-test", "drl_gpt-prior-test", "drl_gpt-test"]
    with pytest.raises(AgentError, match=r"mlp-test is incomplete: missing model.onnx"):
        agents.load("mlp-test", registry=root)
    with pytest.raises(AgentError, match=r"no agent 'notes' in .*: bc-test, drl_gpt-prior-test, drl_gpt-test"):
        agents.load("notes", registry=root)
    weights = root / "drl_gpt-test" / registry.DQN_WEIGHTS
    data = bytearray(weights.read_bytes())
    data[-1] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(AgentError, match=r"model.safetensors differ from what agent.json records"):
        agents.load("drl_gpt-test", registry=root)


def test_the_card_says_where_an_agent_comes_from_and_how_it_scores(exported):
    card = agents.card("drl_gpt-test", exported)
    assert card["scenario"] == "default" and card["preset"] == "quick" and card["commit"] == COMMIT
    assert card["command"] == "intersection-gym reproduce --preset quick --out runs/quick"
    assert card["training_seed"] == 0 and card["history_length"] == 2 and card["kind"] == "dqn"
    assert "step 800 of 1,200, chosen among 2 candidates" in card["selected_on"]["text"]
    tes = card["tes"]
    assert tes["episodes"] == 3 and tes["seeds"] == [TES[0], TES[-1]]
    for outcome in ("success", "collision", "timeout"):
        low, high = tes[f"{outcome}_rate_ci95"]
        assert 0.0 <= low <= tes[f"{outcome}_rate"] <= high <= 1.0
    assert card["evaluate_command"] == "intersection-gym evaluate --methods --model drl_gpt-test --episodes 3"
    assert "the final policy after 1,200 steps" in agents.card("mlp-test", exported)["selected_on"]["text"]
    assert "after 1 DAgger rounds" in agents.card("bc-test", exported)["selected_on"]["text"]
    text = cards.render_card(card)
    assert text.startswith("### `drl_gpt-test`") and f"commit `{COMMIT}`" in text
    assert "| 3 (seeds 1,000,000..1,000,002) |" in text
    manifest = registry.read_manifest(agents.folder("drl_gpt-test", exported))
    assert manifest["env"]["history_length"] == 2 and manifest["env"]["scenario"] == "default"
    assert manifest["policy"]["class"] == "GPTQPolicy" and manifest["dqn"]["trained_with"] == "DQfD"
    assert not list(Path(exported).rglob("*.zip")) and not list(Path(exported).rglob("*.pkl"))  # no pickles


def test_export_refuses_what_it_cannot_stand_behind(run_folder, exported, tmp_path):
    with pytest.raises(AgentError, match=r"method 'nope' is not a trained policy .* \['drl_gpt_seed0'"):
        export_agent(run_folder, "nope", "x", registry_dir=tmp_path, commit=COMMIT)
    with pytest.raises(AgentError, match=r"agent name 'Bad Name'"):
        export_agent(run_folder, "mlp_seed0", "Bad Name", registry_dir=tmp_path, commit=COMMIT)
    with pytest.raises(AgentError, match=r"does not record the commit .*--commit SHA"):
        export_agent(run_folder, "mlp_seed0", "x", registry_dir=tmp_path)
    with pytest.raises(AgentError, match=r"already exists"):
        export_agent(run_folder, "mlp_seed0", "mlp-test", registry_dir=exported, commit=COMMIT)
    with pytest.raises(AgentError, match=r"gpt_scratch_seed0/model.zip is missing"):
        export_agent(run_folder, "gpt_scratch_seed0", "x", registry_dir=tmp_path, commit=COMMIT)
    assert not list(tmp_path.iterdir())  # nothing written, not even a staging folder


def test_export_replays_the_recorded_episodes_before_putting_the_agent_in_place(run_folder, tmp_path):
    export_agent(run_folder, "mlp_seed0", "mlp-verified", registry_dir=tmp_path / "ok", commit=COMMIT,
                 verify_episodes=1)
    assert agents.names(tmp_path / "ok") == ["mlp-verified"]
    changed = tmp_path / "run"
    shutil.copytree(run_folder, changed)
    job = json.loads((changed / "eval" / "tes" / "mlp_seed0.json").read_text())
    job["records"][0]["travel_time"] += 0.5  # as if the model had changed after its evaluation
    (changed / "eval" / "tes" / "mlp_seed0.json").write_text(json.dumps(job))
    with pytest.raises(AgentError, match=rf"does not replay TES seed {TES[0]} .*travel_time"):
        export_agent(changed, "mlp_seed0", "mlp-changed", registry_dir=tmp_path / "bad", commit=COMMIT,
                     verify_episodes=1)
    assert not list((tmp_path / "bad").iterdir())


def test_agents_command_lists_shows_and_exports(run_folder, exported, tmp_path, capsys):
    from intersection_gym.agents.__main__ import main

    assert main(["list", "--registry", str(exported)]) == 0
    assert "drl_gpt-test: DRL-GPT (pretrained GPT + DQN) (dqn), scenario default, TES success" in \
        capsys.readouterr().out
    assert main(["show", "bc-test", "--registry", str(exported)]) == 0
    assert capsys.readouterr().out.startswith("### `bc-test`")
    assert main(["export", "--run", str(run_folder), "--method", "bc", "--name", "bc-cli", "--to", str(tmp_path),
                 "--commit", COMMIT, "--verify", "0"]) == 0
    assert agents.names(tmp_path) == ["bc-cli"]
    with pytest.raises(SystemExit) as exit_:
        main(["export", "--run", str(tmp_path / "nowhere"), "--method", "bc", "--name", "y", "--to", str(tmp_path),
              "--commit", COMMIT])
    assert exit_.value.code == 1 and "preset.json is missing" in capsys.readouterr().err


def test_the_docs_page_shows_the_shipped_agents():
    page = Path(__file__).parents[2] / "docs" / "agents.md"
    text = page.read_text(encoding="utf-8")
    assert cards.replace_section(text, cards.render_section(), page) == text, (
        "docs/agents.md is out of date with the shipped agents: run `intersection-gym agents docs docs/agents.md`")


def test_the_shipped_agents_fit_the_wheels_budget():
    total = sum(p.stat().st_size for name in agents.list() for p in agents.folder(name).rglob("*") if p.is_file())
    assert total < 10 * 2**20, f"shipped agents take {total / 2**20:.1f} MiB; the wheel may grow by less than 10 MB"


@pytest.mark.parametrize("name", agents.list())
def test_a_shipped_agent_replays_its_cards_first_100_tes_episodes(name):
    """The issue's exactness check: each shipped agent on its card's first 100 TES seeds gives exactly the
    per-episode outcomes recorded when it was exported (no agent is shipped yet: no case runs)."""
    recorded = agents.recorded_outcomes(agents.folder(name))[:100]
    replayed = evaluate_decision_maker(agents.load(name), agents.env_overrides(name), [r["seed"] for r in recorded],
                                       progress=False)
    assert [{k: r[k] for k in ("seed", "outcome", "travel_time", "decisions")} for r in replayed] == recorded
