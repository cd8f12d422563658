"""The DRL stage: one DQN run (a variant and a seed), resumable after a kill.

Variants (the ablation's trained rows): ``drl_gpt`` (GPTQPolicy initialised from the pretrained GPT, the paper's
method), ``gpt_scratch`` (the same architecture, random initialisation) and ``mlp`` (SB3's MlpPolicy). Training
episodes are drawn from TRS (:class:`~intersection_gym.scenario_seeds.TrainingScenarios`); the learning curve
evaluates the greedy policy on the same validation seeds every ``train.eval_every`` steps.

Layout: a finished run is ``runs/<variant>_seed<k>/``: ``model.zip`` (the policy the evaluation uses: with
``evaluate.model = "best"``, the one with the best validation success, earliest of ties; with ``"last"`` the final
one), ``last_model.zip``, ``best_model_<step>.zip``, ``result.json`` and SB3's training log ``progress.csv``
(loss, exploration rate, episode statistics; a resumed run starts ``progress_from_step<N>.csv``). While it trains it
lives in ``runs/.<variant>_seed<k>.partial/``, checkpointed (model + replay buffer + curves) every
``train.checkpoint_every`` steps; a run started again with the same folder resumes from the last complete
checkpoint. It is renamed to its final name only when done, so a finished-looking run is always complete.
Resuming restores the model, optimiser, replay buffer, step count and exploration schedule, but not the random
generators' states: a resumed run is a valid run of the same recipe, not bit-identical to an uninterrupted one.

Test hook: with the environment variable ``INTERSECTION_GYM_HALT_AT_STEP=N`` (:data:`HALT_AT_STEP_ENV`) a run that
reaches ``N`` env steps writes ``halted_at_step`` (the step) into its partial folder and then waits, doing nothing,
to be killed (it raises after :data:`HALT_SECONDS`), so that a test kills it at a known step.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.logger import CSVOutputFormat, Logger
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor

from intersection_gym import ENV_ID
from intersection_gym.atomic_files import replace_dir, write_json, write_text
from intersection_gym.config import IntersectionConfig
from intersection_gym.reproduce.preset import SHORT_CONTEXT_PREFIX, Preset, is_finetuned, prior_temperature
from intersection_gym.scenario_seeds import VALIDATION_SEEDS, SuccessiveScenarios, TrainingScenarios
from intersection_gym.training_callbacks import (
    EpisodeOutcomeCallback,
    ResumableCheckpoint,
    SeededEvalCallback,
    load_resumable,
)
from sb3_gpt import DQfD, gpt_policy_kwargs, history_replay_kwargs, read_checkpoint_config

HALT_AT_STEP_ENV = "INTERSECTION_GYM_HALT_AT_STEP"  # the test hook (module docstring); unset in normal use
HALT_SECONDS = 600.0  # a halted run that nobody kills raises after this long


def run_name(variant: str, seed: int) -> str:
    return f"{variant}_seed{seed}"


def history_length(preset: Preset, variant: str) -> int:
    """Steps of history a variant observes: the GPT's context for GPT variants (``drl_gpt_k<K>``: ``K``), 1 for the
    MLP."""
    if variant == "mlp":
        return 1
    if variant.startswith(SHORT_CONTEXT_PREFIX):
        return preset.pretrain.ablation_context_length
    return preset.pretrain.context_length


def pretrained_folder(variant: str) -> str:
    """The checkpoint folder (in the run's ``--out``) a variant starts from or takes its architecture from: ``gpt``,
    or ``gpt_k<K>`` for ``drl_gpt_k<K>``."""
    return f"gpt_k{variant.removeprefix(SHORT_CONTEXT_PREFIX)}" if variant.startswith(SHORT_CONTEXT_PREFIX) else "gpt"


def needs_pretraining(variant: str) -> bool:
    """Whether a variant's run reads the pretrained GPT (:func:`pretrained_folder`): every one but ``mlp``."""
    return variant != "mlp"


def train_run(preset: Preset, runs_dir: Path, checkpoint: Path, variant: str, seed: int,
              progress: Any = None) -> dict:
    """Train (or finish training) one run; return its ``result.json`` content.

    :param checkpoint: the pretrained GPT that a fine-tuned variant starts from and ``gpt_scratch`` takes its
        architecture from (:func:`pretrained_folder`).
    :param progress: optional queue; ``(run name, env steps done)`` is put on it as the run goes, and once more at
        its end.
    """
    import torch

    torch.set_num_threads(1)  # runs train side by side, one core each; more threads oversubscribe the cores
    name = run_name(variant, seed)
    final, partial = runs_dir / name, runs_dir / f".{name}.partial"
    if (final / "result.json").is_file():
        return _reported(json.loads((final / "result.json").read_text()), progress, name)
    if (partial / "result.json").is_file():  # finished, but stopped before the rename
        shutil.rmtree(partial / "checkpoint", ignore_errors=True)
        replace_dir(partial, final)
        return _reported(json.loads((final / "result.json").read_text()), progress, name)
    partial.mkdir(parents=True, exist_ok=True)
    train_cfg = preset.train
    config = preset.env_config(observation={"history_length": history_length(preset, variant)})
    env = training_env(config, train_cfg.n_envs)
    # its own SUMO (in a worker process), wrapped like the training env, as SB3's EvalCallback expects; every
    # evaluation plays validation seeds VALIDATION_SEEDS.start + k, k < eval_episodes (SuccessiveScenarios)
    if train_cfg.n_envs == 1:
        eval_env = DummyVecEnv([lambda: Monitor(SuccessiveScenarios(gym.make(ENV_ID, config=config)))])
    else:
        eval_env = VecMonitor(DummyVecEnv([lambda: SuccessiveScenarios(gym.make(ENV_ID, config=config))]))
    evaluations = SeededEvalCallback(eval_env, eval_seed=VALIDATION_SEEDS.start,
                                     n_eval_episodes=train_cfg.eval_episodes,
                                     eval_freq=train_cfg.eval_every // train_cfg.n_envs, deterministic=True,
                                     log_path=str(partial), best_success_dir=partial,
                                     keep_every_evaluation=preset.evaluate.selection_episodes > 0, verbose=0)
    outcomes = EpisodeOutcomeCallback()
    saver = ResumableCheckpoint(partial / "checkpoint", train_cfg.checkpoint_every // train_cfg.n_envs,
                                state=lambda: {"evaluations": evaluations.state(), "outcomes": outcomes.state(),
                                               "resumed_at": resumed_at, "seconds": seconds_before + elapsed()})
    resumed_at: list[int] = []
    seconds_before, started = 0.0, time.perf_counter()
    sb3_log: Logger | None = None

    def elapsed() -> float:
        return time.perf_counter() - started

    try:
        algorithm = DQfD if uses_dqfd(preset, variant) else DQN
        loaded = load_resumable(partial / "checkpoint", env, algorithm=algorithm, device="cpu")
        if loaded is None:
            model = algorithm("MlpPolicy" if variant == "mlp" else "GPTQPolicy", env, seed=seed, verbose=0,
                              device="cpu", **_dqn_kwargs(preset, variant, checkpoint))
        else:
            model, manifest = loaded
            state = manifest["state"]
            evaluations.restore(state["evaluations"])
            outcomes.restore(state["outcomes"])
            resumed_at = [*state["resumed_at"], model.num_timesteps]
            seconds_before = state["seconds"]
            model.set_random_seed(seed + model.num_timesteps)  # a fresh, reproducible draw after the resume
        if uses_margin_loss(preset, variant):  # demonstrations are not saved with the model: attach them again
            model.set_demonstrations(*demonstration_pairs(checkpoint, history_length(preset, variant)))
        # SB3's own logger would make an empty tempdir/SB3-<time> folder per run; log to the run's folder instead
        log_file = "progress.csv" if loaded is None else f"progress_from_step{model.num_timesteps}.csv"
        sb3_log = Logger(folder=str(partial), output_formats=[CSVOutputFormat(str(partial / log_file))])
        model.set_logger(sb3_log)
        callbacks = [evaluations, outcomes, saver]
        if os.environ.get(HALT_AT_STEP_ENV):
            callbacks.append(_HaltAtStep(int(os.environ[HALT_AT_STEP_ENV]), partial / "halted_at_step"))
        if progress is not None:
            progress.put((name, int(model.num_timesteps)))  # a resumed run starts with its steps done
            callbacks.append(_ProgressMessages(progress, name))
        remaining = train_cfg.steps - model.num_timesteps
        if remaining > 0:
            model.learn(remaining, callback=CallbackList(callbacks), reset_num_timesteps=loaded is None,
                        progress_bar=False)
        seconds = seconds_before + elapsed()
        model.save(partial / "last_model.zip")
    finally:
        env.close()
        eval_env.close()
        if sb3_log is not None:
            sb3_log.close()
    steps = np.asarray(evaluations.evaluations_timesteps)
    result = {
        "variant": variant, "seed": seed, "steps": int(model.num_timesteps), "train_seconds": seconds,
        "env_steps_per_s": train_cfg.steps / seconds if seconds > 0 else None, "resumed_at": resumed_at,
        "eval_steps": steps.tolist(), "eval_seeds": [VALIDATION_SEEDS.start,
                                                     VALIDATION_SEEDS.start + train_cfg.eval_episodes],
        "eval_success": [float(np.mean(s)) for s in evaluations.evaluations_successes],
        "train_collisions": outcomes.collision_curve(steps).tolist(),
        "train_episodes": len(outcomes.episodes), "train_collisions_total": outcomes.collisions,
    }
    if preset.evaluate.model == "best":
        step, success = evaluations.best_success_step, evaluations.best_success
        chosen = evaluations.best_success_file(step)
    else:
        step, success, chosen = int(model.num_timesteps), result["eval_success"][-1], partial / "last_model.zip"
    shutil.copyfile(chosen, partial / "model.zip")
    for stale in partial.glob("best_model_*.zip"):
        if stale != chosen:
            stale.unlink()
    result["evaluated_model"] = {"which": preset.evaluate.model, "step": step, "validation_success": success}
    if preset.evaluate.selection_episodes:
        result["selection_candidates"] = keep_candidates(partial, steps, result["eval_success"],
                                                         preset.evaluate.selection_candidates)
    write_json(partial / "result.json", result)  # last: a partial folder with result.json is complete
    shutil.rmtree(partial / "checkpoint", ignore_errors=True)
    replace_dir(partial, final)
    return _reported(result, progress, name)


def keep_candidates(folder: Path, steps: np.ndarray, successes: list[float], how_many: int) -> list[int]:
    """Keep the ``how_many`` policies of ``folder/model_step<step>.zip`` with the best learning-curve success
    (earliest of ties), delete the others; return the kept steps, in step order."""
    ranked = sorted(zip(steps.tolist(), successes), key=lambda step_success: (-step_success[1], step_success[0]))
    kept = sorted(int(step) for step, _ in ranked[:how_many])
    for step, _ in ranked[how_many:]:
        (folder / f"model_step{int(step)}.zip").unlink(missing_ok=True)
    return kept


def _reported(result: dict, progress: Any, name: str) -> dict:
    """``result``, after telling ``progress`` (if any) that the run's steps are all done."""
    if progress is not None:
        progress.put((name, int(result["steps"])))
    return result


def uses_margin_loss(preset: Preset, variant: str) -> bool:
    """Whether a run fine-tunes with DQfD's margin loss: ``drl_gpt`` (``_k<K>``) with ``train.margin_weight > 0``."""
    return is_finetuned(variant) and preset.train.margin_weight > 0


def uses_prior(preset: Preset, variant: str) -> bool:
    """Whether a run fine-tunes regularised toward its clone: ``drl_gpt`` (``_k<K>``) with a
    :func:`prior_temperature` above 0."""
    return is_finetuned(variant) and prior_temperature(preset) > 0


def uses_dqfd(preset: Preset, variant: str) -> bool:
    """Whether a run trains with ``sb3_gpt.DQfD`` rather than SB3's DQN: for the margin loss, or for the soft TD
    target of a run regularised toward its clone (whose loop DQfD's ``train`` has)."""
    return uses_margin_loss(preset, variant) or uses_prior(preset, variant)


def demonstration_pairs(checkpoint: Path, context_length: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``(observation, demonstrated action)`` pairs the GPT at ``checkpoint`` was cloned on: the training
    split of its demonstrations plus its DAgger episodes (if any), as the env shows observations (``(N, F)`` at
    ``K = 1``, else ``(K, N, F)`` padded at episode starts as in pretraining)."""
    import torch

    from intersection_gym.data.dataset import load_episodes, load_split
    from sb3_gpt.pretrain import make_windows

    demos, dagger = checkpoint_datasets(checkpoint)
    episodes = load_split(demos, "train")
    if dagger is not None:
        episodes += load_episodes(dagger)
    windows = make_windows(episodes, context_length)
    obs, actions, _, _ = windows.batch(torch.arange(len(windows)))
    obs = obs[:, 0] if context_length == 1 else obs
    return obs.numpy(), actions[:, -1].numpy()


def checkpoint_datasets(checkpoint: Path | str) -> tuple[Path, Path | None]:
    """The demonstrations and the DAgger episodes (``None`` without DAgger) a reproduction's GPT checkpoint was
    cloned on. Its metadata stores them relative to the checkpoint's parent folder (the run's ``--out``); absolute
    paths (checkpoints written before) are taken as they are."""
    checkpoint = Path(checkpoint)
    metadata = read_checkpoint_config(checkpoint)["metadata"]
    dagger = metadata.get("dagger_dataset")
    return checkpoint.parent / metadata["dataset"], (checkpoint.parent / dagger) if dagger else None


def training_env(config: IntersectionConfig, n_envs: int = 1) -> Any:
    """The env DQN trains on: episodes drawn from TRS; with ``n_envs > 1``, that many simulator processes
    (SB3's ``SubprocVecEnv``, one libsumo simulation each; SB3 seeds them ``seed, seed + 1, ...``)."""
    if n_envs == 1:
        return Monitor(TrainingScenarios(gym.make(ENV_ID, config=config)))
    factory = functools.partial(_make_training_env, config.to_dict())
    return VecMonitor(SubprocVecEnv([factory] * n_envs, start_method="spawn"))


def _make_training_env(config: dict) -> gym.Env:
    return TrainingScenarios(gym.make(f"intersection_gym:{ENV_ID}", config=config))


def _dqn_kwargs(preset: Preset, variant: str, checkpoint: Path) -> dict:
    recipe = preset.train.finetune if is_finetuned(variant) else preset.train.scratch
    kwargs = {**preset.train.common, **recipe}
    if uses_margin_loss(preset, variant):
        kwargs.update(margin=preset.train.margin, margin_weight=preset.train.margin_weight)
    if uses_dqfd(preset, variant):
        kwargs["huber_delta"] = preset.train.huber_delta
    policy_kwargs = dict(kwargs.pop("policy_kwargs", {}))
    if history_length(preset, variant) > 1:
        # (K, N, F) observations share K - 1 steps with the next: store each step once (sb3_gpt.history_buffer)
        kwargs.update(history_replay_kwargs(kwargs.pop("n_steps", 1), kwargs.get("gamma", 0.99)))
    if is_finetuned(variant):
        policy_kwargs = gpt_policy_kwargs(checkpoint, **policy_kwargs)
    elif variant == "gpt_scratch":
        # the ablation's "GPT architecture from scratch": the pretrained model's architecture, random weights
        policy_kwargs.setdefault("gpt_config", dataclasses.asdict(read_checkpoint_config(checkpoint)["gpt_config"]))
    return {**kwargs, "policy_kwargs": policy_kwargs or None}


class _HaltAtStep(BaseCallback):
    """The test hook (module docstring): at ``step`` env steps, write the step to ``marker`` and wait to be killed."""

    def __init__(self, step: int, marker: Path) -> None:
        super().__init__()
        self.step, self.marker = step, marker

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.step:
            write_text(self.marker, str(self.num_timesteps))
            time.sleep(HALT_SECONDS)
            raise RuntimeError(f"{HALT_AT_STEP_ENV}: halted at step {self.num_timesteps}, not killed within "
                               f"{HALT_SECONDS:.0f} s")
        return True


class _ProgressMessages(BaseCallback):
    """Reports the run's env steps done to the main process's progress bar, every 250 calls and at the end."""

    def __init__(self, queue: Any, name: str) -> None:
        super().__init__()
        self.queue, self.name = queue, name

    def _on_step(self) -> bool:
        if self.n_calls % 250 == 0:
            self.queue.put((self.name, int(self.num_timesteps)))
        return True

    def _on_training_end(self) -> None:
        self.queue.put((self.name, int(self.num_timesteps)))
