"""Does GPT pretraining help DQN here? The paper's central claim, measured.

    python -m intersection_gym.pretraining_study --out runs/pretraining_study [--steps 20000] [--seeds 0 1 2]

Stages (each writes into ``--out`` and is reused by a later run unless ``--force``):

1. ``demos/``: expert demonstrations (SUMO's driver, successful episodes only) on training seeds (TRS).
2. ``gpt/``: behaviour-cloning pretraining of the GPT on the demonstrations' 7:3 split; the cloned policy alone
   is evaluated on test seeds (TES).
3. ``runs/<variant>_seed<k>/``: DQN for the same number of env steps from three starts: ``drl_gpt`` (GPTQPolicy
   from the checkpoint, small epsilon: keep the prior), ``gpt_scratch`` (same architecture, random init, SB3's
   default exploration) and ``mlp`` (SB3's MlpPolicy). Every ``--eval-every`` steps the greedy policy is
   evaluated on the same validation scenarios (seeds from 2,000,000: neither TRS nor TES); every training
   episode's outcome is logged (collisions during training = unsafe exploration).
4. ``results.json`` and ``report.md`` + ``curves.png``: success vs env steps and training collisions vs env steps,
   mean +- std over seeds, and the final policies on TES.

Seed ranges: TRS 0.. (demonstrations), TES 1,000,000.. (final tests), validation 2,000,000.. (curves).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from intersection_gym import ENV_ID

VARIANTS = ("drl_gpt", "gpt_scratch", "mlp")
TEST_SEED_START = 1_000_000
VALIDATION_SEED_START = 2_000_000


@dataclass
class StudyConfig:
    """Every setting of the study; ``results.json`` records it."""

    env: dict = field(default_factory=dict)  # env overrides, as for gym.make
    demo_episodes: int = 1000
    context_length: int = 1
    d_model: int = 64
    pretrain_epochs: int = 6
    pretrain_lr: float = 1e-3
    steps: int = 20_000
    seeds: tuple[int, ...] = (0, 1, 2)
    variants: tuple[str, ...] = VARIANTS
    eval_every: int = 4_000
    eval_episodes: int = 50
    test_episodes: int = 200
    # Fine-tuning from the prior: small constant epsilon, small lr, Q head = 2 * logits + 5 (see docs/gpt.md).
    finetune: dict = field(default_factory=lambda: {
        "learning_rate": 3e-5, "exploration_initial_eps": 0.02, "exploration_final_eps": 0.02,
        "policy_kwargs": {"q_init_scale": 2.0, "q_init_offset": 5.0}})
    # From scratch: SB3's default exploration schedule, a usual DQN learning rate.
    scratch: dict = field(default_factory=lambda: {"learning_rate": 1e-4})
    common: dict = field(default_factory=lambda: {
        "learning_starts": 1_000, "target_update_interval": 2_000, "train_freq": 4, "batch_size": 64,
        "buffer_size": 50_000, "gamma": 0.99})


def _write_json(path: Path, value: Any) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as handle:
        json.dump(value, handle, indent=2)
    os.replace(tmp, path)


def evaluate_outcomes(policy: Any, env_overrides: dict, seeds: range, history: int = 1) -> dict[str, float]:
    """Success / collision / timeout rates of ``policy.predict`` (greedy) over one episode per seed."""
    from intersection_gym.evaluation import evaluate_decision_maker

    records = evaluate_decision_maker(policy, {**env_overrides, "history_length": history}, seeds, progress=False)
    return {outcome: sum(r["outcome"] == outcome for r in records) / len(records)
            for outcome in ("success", "collision", "timeout")}


class ClonedPolicy:
    """A pretrained GPT as a decision-maker with SB3's ``predict``: the greedy action of the last step."""

    def __init__(self, model: torch.nn.Module) -> None:
        self.model = model.eval()

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        with torch.no_grad():
            logits = self.model(torch.as_tensor(np.asarray(observation, dtype=np.float32))[None])
        return int(logits[0, -1].argmax()), state


def stage_demos(cfg: StudyConfig, out: Path, force: bool) -> Path:
    from intersection_gym.data.expert import collect

    path = out / "demos"
    if path.exists() and not force:
        return path
    report = collect(cfg.demo_episodes, path, first_seed=0, overrides=cfg.env, overwrite=True)
    _write_json(out / "demos_report.json", report.to_dict())
    return path


def stage_pretrain(cfg: StudyConfig, out: Path, demos: Path, force: bool) -> Path:
    from intersection_gym.data.dataset import load_split
    from sb3_gpt import GPTConfig, pretrain, save_checkpoint

    path = out / "gpt"
    if path.exists() and not force:
        return path
    env = gym.make(ENV_ID, **{**cfg.env, "history_length": cfg.context_length})
    try:
        n, f = env.observation_space.shape[-2:]
        gpt_config = GPTConfig(n_entities=n, n_features=f, n_actions=int(env.action_space.n),
                               context_length=cfg.context_length, d_model=cfg.d_model)
        started = time.perf_counter()
        model, history = pretrain(load_split(demos, "train"), gpt_config, epochs=cfg.pretrain_epochs, batch_size=256,
                                  lr=cfg.pretrain_lr, val_episodes=load_split(demos, "test"), seed=0)
        seconds = time.perf_counter() - started
        cloned = evaluate_outcomes(ClonedPolicy(model), cfg.env, range(TEST_SEED_START,
                                                                         TEST_SEED_START + cfg.test_episodes),
                                   cfg.context_length)
        save_checkpoint(model, path, env.observation_space, env.action_space, overwrite=True,
                        metadata={"dataset": str(demos), "history": history, "pretrain_seconds": seconds,
                                  "behaviour_cloning_on_tes": cloned})
    finally:
        env.close()
    return path


def stage_train(cfg: StudyConfig, out: Path, checkpoint: Path, variant: str, seed: int, force: bool) -> dict:
    from stable_baselines3 import DQN
    from stable_baselines3.common.vec_env import DummyVecEnv

    import sb3_gpt  # noqa: F401 - registers "GPTQPolicy"
    from intersection_gym.training_callbacks import EpisodeOutcomeCallback, SeededEvalCallback
    from sb3_gpt import gpt_policy_kwargs

    run_dir = out / "runs" / f"{variant}_seed{seed}"
    result_path = run_dir / "result.json"
    if result_path.exists() and not force:
        return json.loads(result_path.read_text())
    run_dir.mkdir(parents=True, exist_ok=True)
    history = cfg.context_length if variant != "mlp" else 1
    env_kwargs = {**cfg.env, "history_length": history}
    env = gym.make(ENV_ID, **env_kwargs)
    eval_env = DummyVecEnv([lambda: gym.make(ENV_ID, **env_kwargs)])  # its own SUMO, in a worker process
    kwargs = {**cfg.common, **(cfg.finetune if variant == "drl_gpt" else cfg.scratch)}
    policy_kwargs = dict(kwargs.pop("policy_kwargs", {}))
    if variant == "drl_gpt":
        policy_kwargs = gpt_policy_kwargs(checkpoint, **policy_kwargs)
    policy = "MlpPolicy" if variant == "mlp" else "GPTQPolicy"
    try:
        model = DQN(policy, env, seed=seed, verbose=0, policy_kwargs=policy_kwargs or None, **kwargs)
        evaluations = SeededEvalCallback(eval_env, eval_seed=VALIDATION_SEED_START, n_eval_episodes=cfg.eval_episodes,
                                         eval_freq=cfg.eval_every, deterministic=True, log_path=str(run_dir),
                                         verbose=0)
        outcomes = EpisodeOutcomeCallback()
        started = time.perf_counter()
        model.learn(cfg.steps, callback=[evaluations, outcomes], progress_bar=False)
        seconds = time.perf_counter() - started
        model.save(run_dir / "model.zip")
        steps = np.asarray(evaluations.evaluations_timesteps)
        test = evaluate_outcomes(model, cfg.env, range(TEST_SEED_START, TEST_SEED_START + cfg.test_episodes),
                                 history)
    finally:
        env.close()
        eval_env.close()
    result = {
        "variant": variant, "seed": seed, "train_seconds": seconds, "env_steps_per_s": cfg.steps / seconds,
        "eval_steps": steps.tolist(),
        "eval_success": [float(np.mean(s)) for s in evaluations.evaluations_successes],
        "train_collisions": outcomes.collision_curve(steps).tolist(),
        "train_episodes": len(outcomes.episodes), "train_collisions_total": outcomes.collisions, "test": test,
    }
    _write_json(result_path, result)
    return result


def summarise(results: list[dict], cfg: StudyConfig, checkpoint_info: dict) -> dict:
    by_variant: dict[str, dict] = {}
    for variant in cfg.variants:
        runs = [r for r in results if r["variant"] == variant]
        if not runs:
            continue
        success = np.array([r["eval_success"] for r in runs])
        collisions = np.array([r["train_collisions"] for r in runs])
        by_variant[variant] = {
            "eval_steps": runs[0]["eval_steps"],
            "eval_success_mean": success.mean(0).tolist(), "eval_success_std": success.std(0).tolist(),
            "train_collisions_mean": collisions.mean(0).tolist(), "train_collisions_std": collisions.std(0).tolist(),
            "test_success": [r["test"]["success"] for r in runs],
            "test_collision": [r["test"]["collision"] for r in runs],
            "env_steps_per_s": float(np.mean([r["env_steps_per_s"] for r in runs])),
        }
    return {"config": asdict(cfg), "behaviour_cloning": checkpoint_info, "variants": by_variant}


def write_report(summary: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_success, ax_collisions) = plt.subplots(1, 2, figsize=(11, 4))
    for variant, v in summary["variants"].items():
        steps = np.asarray(v["eval_steps"])
        for ax, key in ((ax_success, "eval_success"), (ax_collisions, "train_collisions")):
            mean, std = np.asarray(v[f"{key}_mean"]), np.asarray(v[f"{key}_std"])
            ax.plot(steps, mean, label=variant)
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
    ax_success.set(xlabel="env steps", ylabel="validation success rate", ylim=(0, 1))
    ax_collisions.set(xlabel="env steps", ylabel="cumulative collisions in training")
    ax_success.legend()
    fig.tight_layout()
    fig.savefig(out / "curves.png.tmp.png", dpi=120)
    os.replace(out / "curves.png.tmp.png", out / "curves.png")
    plt.close(fig)

    bc = summary["behaviour_cloning"]
    lines = [
        "| variant | success at step 0 | success at the end | training collisions | TES success | TES collisions |"
        " env steps/s |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for variant, v in summary["variants"].items():
        s0, s1 = v["eval_success_mean"][0], v["eval_success_mean"][-1]
        sd0, sd1 = v["eval_success_std"][0], v["eval_success_std"][-1]
        lines.append(
            f"| {variant} | {s0:.2f} +- {sd0:.2f} | {s1:.2f} +- {sd1:.2f} | {v['train_collisions_mean'][-1]:.0f} +- "
            f"{v['train_collisions_std'][-1]:.0f} | {np.mean(v['test_success']):.3f} +- "
            f"{np.std(v['test_success']):.3f} | {np.mean(v['test_collision']):.3f} +- "
            f"{np.std(v['test_collision']):.3f} | {v['env_steps_per_s']:.0f} |")
    text = "\n".join([
        "# Pretraining study", "",
        f"Behaviour cloning alone on TES: {bc.get('behaviour_cloning_on_tes')}", "",
        *lines, "", "![curves](curves.png)", "",
    ])
    (out / "report.md").write_text(text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="intersection_gym.pretraining_study", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--steps", type=int, default=StudyConfig.steps)
    parser.add_argument("--seeds", type=int, nargs="+", default=list(StudyConfig.seeds))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    parser.add_argument("--demo-episodes", type=int, default=StudyConfig.demo_episodes)
    parser.add_argument("--eval-every", type=int, default=StudyConfig.eval_every)
    parser.add_argument("--eval-episodes", type=int, default=StudyConfig.eval_episodes)
    parser.add_argument("--test-episodes", type=int, default=StudyConfig.test_episodes)
    parser.add_argument("--force", action="store_true", help="redo finished stages")
    args = parser.parse_args(argv)
    cfg = StudyConfig(steps=args.steps, seeds=tuple(args.seeds), variants=tuple(args.variants),
                      demo_episodes=args.demo_episodes, eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                      test_episodes=args.test_episodes)
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    demos = stage_demos(cfg, args.out, args.force)
    checkpoint = stage_pretrain(cfg, args.out, demos, args.force)
    from sb3_gpt import read_checkpoint_config

    checkpoint_info = read_checkpoint_config(checkpoint)["metadata"]
    results = [stage_train(cfg, args.out, checkpoint, variant, seed, args.force)
               for seed in cfg.seeds for variant in cfg.variants]
    summary = summarise(results, cfg, {k: checkpoint_info[k] for k in ("behaviour_cloning_on_tes",
                                                                       "pretrain_seconds")})
    summary["behaviour_cloning"]["val_accuracy"] = checkpoint_info["history"][-1].get("val_accuracy")
    _write_json(args.out / "results.json", summary)
    write_report(summary, args.out)
    print((args.out / "report.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
