"""Behaviour cloning of a :class:`~sb3_gpt.model.GPT` on demonstration episodes (the paper's Eq. 9).

Training examples are windows of ``K = config.context_length`` consecutive steps, one window ending at every
step of every episode. A window that would start before the episode is left-padded by repeating the episode's
first observation: this is what ``gymnasium.wrappers.FrameStackObservation(env, K, padding_type="reset")``
gives at the start of an episode, so the model is trained on exactly the histories DQN will show it. The loss
is the cross-entropy of the demonstrated action at every real (not padded) position of the window, plus,
optionally, ``aux_weight`` times the MSE of a next-observation prediction.

Batches are shuffled windows at every ``K`` (``window_runs`` trades that for cheaper epochs); a step that several
windows of a batch share is encoded once (:meth:`WindowDataset.step_batch`).
Optimisation follows nanoGPT: AdamW (PyTorch's fused implementation) with weight decay on matrices only, linear
warmup then cosine decay to a tenth of ``lr``, gradient-norm clipping. ``seed`` fixes the initialisation and the batch
order.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from sb3_gpt.model import GPT, GPTConfig

IGNORE = -100  # action target of a padded position (torch's cross-entropy ignore_index)


@dataclass
class WindowDataset:
    """All windows of a list of episodes, stored once (padded per episode) and gathered by index.

    :param obs: ``(S, N, F)``, episodes concatenated, each preceded by ``K - 1`` copies of its first observation
    :param actions: ``(S,)`` int64, ``IGNORE`` at padded positions
    :param next_obs: ``(S, N, F)``, the observation after each position (zeros where unknown)
    :param has_next: ``(S,)`` bool, False at padded positions and where the episode gives no next observation
    :param starts: ``(W,)`` start index in ``obs`` of every window
    :param context_length: ``K``
    """

    obs: torch.Tensor
    actions: torch.Tensor
    next_obs: torch.Tensor
    has_next: torch.Tensor
    starts: torch.Tensor
    context_length: int

    def __len__(self) -> int:
        return len(self.starts)

    def batch(self, window_ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """:return: ``(obs (B,K,N,F), actions (B,K), next_obs (B,K,N,F), has_next (B,K))`` of these windows"""
        idx = self.starts[window_ids, None] + torch.arange(self.context_length)
        return self.obs[idx], self.actions[idx], self.next_obs[idx], self.has_next[idx]

    def step_batch(self, window_ids: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`batch` with each step stored once: ``(steps (S,N,F), windows (B,K), actions, next_obs, has_next)``
        where ``steps[windows]`` is ``batch(window_ids)[0]`` (for :meth:`~sb3_gpt.model.GPT.hidden_of_steps`)."""
        idx = self.starts[window_ids, None] + torch.arange(self.context_length)
        unique, windows = torch.unique(idx, return_inverse=True)
        return self.obs[unique], windows, self.actions[idx], self.next_obs[idx], self.has_next[idx]


def make_windows(episodes: Sequence[Any], context_length: int) -> WindowDataset:
    """Turn episodes into one window per step (see the module docstring for the padding rule).

    :param episodes: objects with ``observations`` (``(T + 1, N, F)`` or ``(T, N, F)``) and ``actions``
        (``(T,)`` ints) as attributes (e.g. minari's ``EpisodeData``) or as mapping keys
    :param context_length: ``K``
    :return: the windows
    :raises ValueError: on an empty list, inconsistent shapes, or non-integer actions
    """
    k = context_length
    obs_parts, act_parts, next_parts, has_next_parts, starts = [], [], [], [], []
    offset, row_shape = 0, None
    for i, episode in enumerate(episodes):
        obs, actions = _episode_arrays(episode, i)
        t = len(actions)
        if t == 0:
            continue
        if row_shape is None:
            row_shape = obs.shape[1:]
        if obs.shape[1:] != row_shape:
            raise ValueError(f"episode {i}: observation rows {obs.shape[1:]} differ from earlier {row_shape}")
        pad = np.repeat(obs[:1], k - 1, axis=0)
        next_obs = np.zeros((t,) + row_shape, dtype=np.float32)
        n_next = min(t, len(obs) - 1)
        next_obs[:n_next] = obs[1 : n_next + 1]
        has_next = np.arange(t) < n_next

        obs_parts += [pad, obs[:t]]
        act_parts += [np.full(k - 1, IGNORE, dtype=np.int64), actions]
        next_parts += [np.zeros_like(pad), next_obs]
        has_next_parts += [np.zeros(k - 1, dtype=bool), has_next]
        starts.append(offset + np.arange(t))
        offset += t + k - 1
    if not starts:
        raise ValueError("no episode with at least one step")
    return WindowDataset(
        obs=torch.from_numpy(np.concatenate(obs_parts)),
        actions=torch.from_numpy(np.concatenate(act_parts)),
        next_obs=torch.from_numpy(np.concatenate(next_parts)),
        has_next=torch.from_numpy(np.concatenate(has_next_parts)),
        starts=torch.from_numpy(np.concatenate(starts)),
        context_length=k,
    )


def pretrain(
    episodes: Sequence[Any],
    config: GPTConfig | None = None,
    *,
    epochs: int = 10,
    batch_size: int = 64,
    lr: float = 3e-4,
    weight_decay: float = 0.1,
    warmup_steps: int = 100,
    grad_clip: float = 1.0,
    val_episodes: Sequence[Any] | None = None,
    seed: int = 0,
    aux_weight: float = 0.0,
    action_weights: Sequence[float] | None = None,
    progress: bool = True,
    device: str | torch.device = "cpu",
    window_runs: int = 1,
) -> tuple[GPT, list[dict[str, float]]]:
    """Behaviour-clone a GPT on demonstration episodes.

    :param episodes: training episodes (see :func:`make_windows` for the accepted forms)
    :param config: the architecture; ``None`` infers ``N, F`` from the observations and ``A`` as the largest
        demonstrated action + 1, with the other fields at their defaults (pass a config when some action may
        never be demonstrated)
    :param epochs: passes over all training windows
    :param batch_size: windows per gradient step
    :param lr: peak learning rate
    :param weight_decay: AdamW weight decay on weight matrices and embeddings (not biases or norms)
    :param warmup_steps: steps of linear warmup before the cosine decay
    :param grad_clip: max gradient norm (``0`` disables clipping)
    :param val_episodes: held-out episodes, evaluated after every epoch
    :param seed: seeds the initialisation (torch) and the batch order (numpy)
    :param aux_weight: weight of the next-observation MSE (needs ``config.aux_next_obs``)
    :param action_weights: one positive weight per action for the training cross-entropy (``torch``'s ``weight``:
        a weighted mean over positions); e.g. a larger weight on braking makes mistaking a demonstrated brake
        costlier. ``None``: all 1. Validation metrics stay unweighted
    :param progress: show a tqdm progress bar
    :param device: where to train
    :param window_runs: 1 (default): batches of shuffled windows; ``n > 1``: runs of ``n`` consecutive windows in a
        random order, which share their steps (an epoch costs up to ``K`` times less) but learn far less per epoch
        (measured: docs/results.md, the occluded experiment); kept for that comparison
    :return: ``(model, history)``: the model after the last epoch, in eval mode, and one dict per epoch with
        ``epoch``, ``lr``, ``train_loss`` (mean objective), ``train_action_loss``, ``train_accuracy`` (greedy
        action accuracy at the last window position); with ``val_episodes`` also ``val_loss`` (cross-entropy
        over all real positions) and ``val_accuracy`` (at the last window position, i.e. what DQN acts on);
        with ``aux_weight > 0`` also ``train_aux_loss`` and ``val_aux_loss``
    """
    if config is None:
        config = infer_config(episodes)
    if aux_weight > 0 and not config.aux_next_obs:
        raise ValueError("aux_weight > 0 needs a config with aux_next_obs=True")
    if epochs < 1 or batch_size < 1 or window_runs < 1:
        raise ValueError(f"epochs = {epochs}, batch_size = {batch_size}, window_runs = {window_runs}: each must be "
                         ">= 1")
    weights = None
    if action_weights is not None:
        weights = torch.as_tensor(action_weights, dtype=torch.float32)
        if weights.shape != (config.n_actions,) or not bool(torch.all(torch.isfinite(weights) & (weights > 0))):
            raise ValueError(f"action_weights = {list(action_weights)!r}; expected {config.n_actions} positive "
                             "finite numbers, one per action")
        weights = weights.to(device)
    train = make_windows(episodes, config.context_length)
    val = make_windows(val_episodes, config.context_length) if val_episodes else None
    for name, data in (("episodes", train), ("val_episodes", val)):
        if data is not None:
            _check_data(data, config, name)

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = GPT(config).to(device)
    # fused: one kernel per parameter group instead of a loop over 40-odd tensors, as GPTQPolicy's Adam
    optimizer = torch.optim.AdamW(_param_groups(model, weight_decay), lr=lr, betas=(0.9, 0.95), fused=True)
    steps_per_epoch = math.ceil(len(train) / batch_size)
    schedule = _warmup_cosine(warmup_steps, epochs * steps_per_epoch)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, schedule)

    history: list[dict[str, float]] = []
    bar = tqdm(total=epochs * steps_per_epoch, disable=not progress, desc="pretrain", unit="step")
    for epoch in range(epochs):
        model.train()
        sums = {"train_loss": 0.0, "train_action_loss": 0.0, "train_aux_loss": 0.0, "train_accuracy": 0.0}
        for ids in _batch_order(len(train), window_runs, rng).split(batch_size):
            batch = [t.to(device) for t in train.step_batch(ids)]
            loss, action_loss, aux_loss, correct = _losses(model, *batch, aux_weight=aux_weight,
                                                           action_weights=weights)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
            optimizer.step()
            scheduler.step()
            n = len(ids)
            sums["train_loss"] += loss.item() * n
            sums["train_action_loss"] += action_loss.item() * n
            sums["train_aux_loss"] += aux_loss.item() * n
            sums["train_accuracy"] += correct
            bar.update()
            bar.set_postfix(epoch=epoch, loss=f"{loss.item():.4f}")
        metrics = {"epoch": float(epoch), "lr": optimizer.param_groups[0]["lr"]}
        metrics |= {key: value / len(train) for key, value in sums.items()}
        if val is not None:
            metrics |= evaluate(model, val, batch_size=max(batch_size, 256), aux_weight=aux_weight)
        if aux_weight <= 0:
            metrics.pop("train_aux_loss")
        history.append(metrics)
        if progress:
            bar.write(_format_metrics(metrics))
    bar.close()
    return model.eval(), history


@torch.no_grad()
def evaluate(model: GPT, data: WindowDataset, *, batch_size: int = 256, aux_weight: float = 0.0) -> dict[str, float]:
    """Mean validation metrics of ``model`` on ``data``.

    :return: ``val_loss`` (action cross-entropy over all real positions), ``val_accuracy`` (greedy action
        accuracy at the last window position), and ``val_aux_loss`` when ``aux_weight > 0``
    """
    model.eval()
    device = next(model.parameters()).device
    ce_sum, n_positions, correct, aux_sum = 0.0, 0, 0, 0.0
    for ids in torch.arange(len(data)).split(batch_size):  # consecutive windows: each step is encoded once
        steps, windows, actions, next_obs, has_next = (t.to(device) for t in data.step_batch(ids))
        hidden = model.hidden_of_steps(steps, windows)
        logits = model.action_head(hidden)
        ce_sum += F.cross_entropy(logits.flatten(0, 1), actions.flatten(), ignore_index=IGNORE, reduction="sum").item()
        n_positions += int((actions != IGNORE).sum())
        correct += int((logits[:, -1].argmax(-1) == actions[:, -1]).sum())
        if aux_weight > 0:
            aux_sum += _masked_mse(model.predict_next_obs(hidden), next_obs, has_next).item() * len(ids)
    metrics = {"val_loss": ce_sum / n_positions, "val_accuracy": correct / len(data)}
    if aux_weight > 0:
        metrics["val_aux_loss"] = aux_sum / len(data)
    return metrics


def infer_config(episodes: Sequence[Any], **overrides: Any) -> GPTConfig:
    """A default :class:`GPTConfig` for these episodes: ``N, F`` from the observations, ``A = max action + 1``.

    :param overrides: other :class:`GPTConfig` fields
    """
    obs, _ = _episode_arrays(episodes[0], 0)
    n_actions = 1 + max(int(np.max(_episode_arrays(e, i)[1], initial=0)) for i, e in enumerate(episodes))
    return GPTConfig(n_entities=obs.shape[1], n_features=obs.shape[2], n_actions=n_actions, **overrides)


def _batch_order(n_windows: int, window_runs: int, rng: np.random.Generator) -> torch.Tensor:
    """One epoch's window order: a permutation (``window_runs = 1``), or runs of ``window_runs`` consecutive windows
    in a random order, whose shared steps a batch encodes once (cheaper epochs at ``K > 1``, less diverse batches)."""
    if window_runs == 1:
        return torch.from_numpy(rng.permutation(n_windows))
    runs = torch.from_numpy(rng.permutation(math.ceil(n_windows / window_runs)))
    order = (runs[:, None] * window_runs + torch.arange(window_runs)).flatten()
    return order[order < n_windows]


def _losses(
    model: GPT,
    steps: torch.Tensor,
    windows: torch.Tensor,
    actions: torch.Tensor,
    next_obs: torch.Tensor,
    has_next: torch.Tensor,
    aux_weight: float,
    action_weights: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """:return: ``(objective, action cross-entropy, aux MSE, correct greedy actions at the last position)`` of the
    windows ``steps[windows]``"""
    hidden = model.hidden_of_steps(steps, windows)
    logits = model.action_head(hidden)
    action_loss = F.cross_entropy(logits.flatten(0, 1), actions.flatten(), weight=action_weights,
                                  ignore_index=IGNORE)
    aux_loss = torch.zeros((), device=steps.device)
    if aux_weight > 0:
        aux_loss = _masked_mse(model.predict_next_obs(hidden), next_obs, has_next)
    correct = int((logits[:, -1].argmax(-1) == actions[:, -1]).sum())
    return action_loss + aux_weight * aux_loss, action_loss, aux_loss, correct


def _masked_mse(prediction: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the positions where ``mask`` is True (0 if there are none)."""
    err = ((prediction - target) ** 2).mean(dim=(-2, -1))
    return (err * mask).sum() / mask.sum().clamp(min=1)


def _param_groups(model: torch.nn.Module, weight_decay: float) -> list[dict[str, Any]]:
    """nanoGPT's rule: decay parameters with 2+ dimensions (matrices, embeddings), not biases and norms."""
    params = [p for p in model.parameters() if p.requires_grad]
    return [
        {"params": [p for p in params if p.dim() >= 2], "weight_decay": weight_decay},
        {"params": [p for p in params if p.dim() < 2], "weight_decay": 0.0},
    ]


def _warmup_cosine(warmup_steps: int, total_steps: int, min_ratio: float = 0.1) -> Any:
    """LR multiplier: linear from ``1/warmup`` to 1 over ``warmup_steps``, then cosine down to ``min_ratio``."""

    def multiplier(step: int) -> float:
        if step < warmup_steps:
            return (step + 1) / warmup_steps
        progress = min(1.0, (step - warmup_steps) / max(1, total_steps - warmup_steps))
        return min_ratio + 0.5 * (1.0 - min_ratio) * (1.0 + math.cos(math.pi * progress))

    return multiplier


def _episode_arrays(episode: Any, index: int) -> tuple[np.ndarray, np.ndarray]:
    """``(observations float32 (T or T+1, N, F), actions int64 (T,))`` of one episode, checked."""
    if isinstance(episode, Mapping):
        obs, actions = episode["observations"], episode["actions"]
    else:
        obs, actions = episode.observations, episode.actions
    obs = np.asarray(obs, dtype=np.float32)
    actions = np.asarray(actions)
    if actions.ndim == 2 and actions.shape[1] == 1:
        actions = actions[:, 0]
    if obs.ndim != 3:
        raise ValueError(f"episode {index}: observations must be (T or T+1, N, F), got shape {obs.shape}")
    if actions.ndim != 1 or not np.issubdtype(actions.dtype, np.integer):
        raise ValueError(f"episode {index}: actions must be (T,) integers, got {actions.dtype} {actions.shape}")
    if len(obs) not in (len(actions), len(actions) + 1):
        raise ValueError(f"episode {index}: {len(obs)} observations for {len(actions)} actions (need T or T+1)")
    return obs, actions.astype(np.int64)


def _check_data(data: WindowDataset, config: GPTConfig, name: str) -> None:
    rows = tuple(data.obs.shape[1:])
    if rows != (config.n_entities, config.n_features):
        raise ValueError(
            f"{name}: observation rows {rows} do not match config ({config.n_entities}, {config.n_features})"
        )
    real = data.actions[data.actions != IGNORE]
    if len(real) and (real.min() < 0 or real.max() >= config.n_actions):
        raise ValueError(f"{name}: actions must be in [0, {config.n_actions}), got [{real.min()}, {real.max()}]")


def _format_metrics(metrics: dict[str, float]) -> str:
    return "  ".join(f"{key}={value:.4g}" for key, value in metrics.items())


def main(argv: Sequence[str] | None = None) -> None:
    """Pretrain on a Minari dataset and save a checkpoint (``python -m sb3_gpt.pretrain --help``)."""
    parser = argparse.ArgumentParser(
        prog="python -m sb3_gpt.pretrain",
        description="Behaviour-clone a GPT on a Minari dataset and save an sb3_gpt checkpoint.",
    )
    parser.add_argument("dataset", help="Minari dataset id (loaded offline with minari.load_dataset)")
    parser.add_argument("output", help="checkpoint directory to write")
    parser.add_argument("--context-length", type=int, default=1, help="K, steps of history per window")
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--lr", type=float, default=3e-4)
    parser.add_argument("--val-fraction", type=float, default=0.3, help="held-out share of episodes (by episode)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if not 0.0 <= args.val_fraction < 1.0:  # 1 or more would leave nothing to train on
        parser.error(f"--val-fraction {args.val_fraction}: expected a share in [0, 1)")

    import minari  # optional dependency, only for this CLI

    from sb3_gpt.checkpoint import save_checkpoint

    dataset = minari.load_dataset(args.dataset)
    episodes = list(dataset.iterate_episodes())
    n_val = int(round(args.val_fraction * len(episodes)))
    order = np.random.default_rng(args.seed).permutation(len(episodes))
    train = [episodes[i] for i in order[n_val:]]
    val = [episodes[i] for i in order[:n_val]] or None
    n, f = dataset.observation_space.shape[-2:]
    config = GPTConfig(n, f, int(dataset.action_space.n), context_length=args.context_length)
    model, history = pretrain(
        train, config, epochs=args.epochs, batch_size=args.batch_size, lr=args.lr, val_episodes=val, seed=args.seed
    )
    metadata = {"dataset": args.dataset, "train_episodes": len(train), "seed": args.seed, "history": history}
    save_checkpoint(model, args.output, dataset.observation_space, dataset.action_space, metadata)
    print(f"saved {args.output}")


if __name__ == "__main__":
    main()
