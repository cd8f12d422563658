"""``GPTQPolicy``: a DQN policy whose Q-network is a (pretrained) :class:`~sb3_gpt.model.GPT`.

The Q-network is ``GPTFeaturesExtractor`` (the GPT backbone, last time step) followed by one
``Linear(d_model, A)``, the shape of the GPT's action head. From a checkpoint, both the backbone and that
Linear take the pretrained weights, so before any update ``argmax Q`` is the pretrained greedy action.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.dqn.policies import DQNPolicy, QNetwork
from torch import nn

from sb3_gpt.checkpoint import CheckpointError, check_spaces, load_checkpoint, read_checkpoint_config
from sb3_gpt.feature_cache import DEFAULT_CAPACITY, FeatureCache
from sb3_gpt.model import GPTBackbone, GPTConfig
from sb3_gpt.prior_q import PriorQNetwork, load_prior


class GPTFeaturesExtractor(BaseFeaturesExtractor):
    """The GPT backbone as an SB3 features extractor: the hidden state of the last time step.

    :param observation_space: ``Box(N, F)`` or ``Box(K, N, F)`` with ``K <= context_length``
    :param gpt_config: the architecture, as a :class:`GPTConfig` or a dict of its fields
    """

    def __init__(self, observation_space: spaces.Box, gpt_config: GPTConfig | dict[str, Any]) -> None:
        config = as_gpt_config(gpt_config)
        check_spaces(config, observation_space, None, where="GPTFeaturesExtractor")
        super().__init__(observation_space, features_dim=config.d_model)
        self.config = config
        self.backbone = GPTBackbone(config)
        # set by GPTQPolicy for a frozen backbone; a plain attribute, so it is neither state nor a submodule
        self.feature_cache: FeatureCache | None = None
        self._backbone_parameters: list[nn.Parameter] | None = None

    def forward(self, observations: th.Tensor) -> th.Tensor:
        """
        :param observations: ``(B, N, F)`` or ``(B, K, N, F)``
        :return: ``(B, d_model)``; from :attr:`feature_cache` when one is set and no gradient can reach the backbone
            (gradients off, or none of its parameters requires one); equal up to float rounding
            (:mod:`sb3_gpt.feature_cache`)
        """
        if self.feature_cache is not None:
            if self._backbone_parameters is None:  # the module tree is fixed once built: walk it once
                self._backbone_parameters = list(self.backbone.parameters())
            if not th.is_grad_enabled() or not any(p.requires_grad for p in self._backbone_parameters):
                return self.feature_cache.features(self._backbone_parameters, observations, self._last_step_features)
        return self._last_step_features(observations)

    def _last_step_features(self, observations: th.Tensor) -> th.Tensor:
        return self.backbone(observations, last_only=True)[:, 0]


class GPTQPolicy(DQNPolicy):
    """DQN policy (online and target Q-networks) built on a GPT, optionally initialised from a checkpoint.

    Use with ``DQN("GPTQPolicy", env, policy_kwargs=...)`` after ``import sb3_gpt``. Prefer
    ``policy_kwargs=gpt_policy_kwargs(checkpoint, ...)``: it stores the architecture next to the path, so
    ``DQN.load`` of the saved model works after the checkpoint directory is gone, damaged or overwritten.

    Architecture: ``gpt_checkpoint`` if given (and, with ``gpt_config``, readable and of that architecture), else
    ``gpt_config``, else a default :class:`GPTConfig` sized from the spaces. Dropout is always 0 here (SB3 runs the
    target network in eval mode).

    Keeping the prior: SB3's default exploration (epsilon 1.0 -> 0.05 over 10% of training) acts randomly at
    first, and large early TD updates can overwrite the prior. Recommended starting point::

        DQN("GPTQPolicy", env, policy_kwargs=gpt_policy_kwargs(path, backbone_lr_scale=0.1),
            learning_rate=1e-4, exploration_initial_eps=0.05, exploration_final_eps=0.05,
            learning_starts=1_000, target_update_interval=1_000, buffer_size=100_000)

    Replay memory: SB3's ``ReplayBuffer`` keeps observations and next observations, ``2 * buffer_size *
    K * N * F * 4`` bytes (half with ``optimize_memory_usage=True``). At K=8, N=16, F=10 that is 1.0 GB per
    100k transitions, 10 GB at SB3's default ``buffer_size=1_000_000``. With a history (K > 1), pass
    ``**sb3_gpt.history_replay_kwargs(n_steps, gamma)`` to the DQN: :class:`~sb3_gpt.HistoryReplayBuffer` stores one
    step per observation, the memory of K = 1, and samples the same batches.

    Cost: the Q head reads the last step only, so the network computes that step alone where it can (see
    :meth:`~sb3_gpt.model.GPTBackbone.forward`); ``predict`` runs under ``torch.inference_mode``.

    :param observation_space: ``Box(N, F)`` or ``Box(K, N, F)``
    :param action_space: ``Discrete(A)``
    :param lr_schedule: learning-rate schedule (given by the algorithm)
    :param gpt_checkpoint: a checkpoint directory written by :func:`~sb3_gpt.checkpoint.save_checkpoint`
    :param gpt_config: the architecture (:class:`GPTConfig` or dict). With ``gpt_checkpoint`` it lets the policy be
        rebuilt when the checkpoint is missing, unreadable or of another architecture (``DQN.load`` after the
        checkpoint was deleted, damaged or overwritten): a warning, then fresh weights that the caller is expected
        to overwrite
    :param backbone_lr_scale: the backbone's learning rate is this times the algorithm's (the Q head's is 1x);
        re-applied at every optimizer step, so SB3's learning-rate schedule still drives both. Finite, ``>= 0``
    :param freeze_backbone: train the Q head only
    :param cache_features: with ``freeze_backbone`` (and without ``torch_compile``), remember the backbone's features
        by observation content, shared by the online and target networks (:class:`~sb3_gpt.feature_cache.FeatureCache`):
        a replay batch then encodes only observations never seen, as ``predict`` encoded the rest when acting.
        Equal to computing them up to float rounding; ignored for a trainable backbone
    :param feature_cache_size: the most observations the cache keeps (default 262,144: 64 MB at ``d_model`` 64)
    :param q_init_scale: from a checkpoint, the Q head starts as ``q_init_scale * logits + q_init_offset``: the
        greedy action is the pretrained one for any ``q_init_scale > 0``, while the scale sets the initial action
        gaps and the offset the initial value level, in the units of the env's returns. Finite, ``> 0``
    :param q_init_offset: see ``q_init_scale``. Finite
    :param prior_temperature: ``beta``; ``> 0`` regularises the Q-learning toward the pretrained policy kept frozen
        (:class:`~sb3_gpt.prior_q.PriorQNetwork`: greedy action ``argmax Q + beta * log pi0``, a soft TD target
        under :class:`~sb3_gpt.DQfD`, whose training loop knows it). The Q head then starts at ``q_init_offset``
        for every action (``q_init_scale`` is unused) and the prior gives the ranking. ``0`` (default): plain DQN
        Q-values. Needs ``gpt_checkpoint`` for a new agent (without one the prior has fresh weights, which only
        ``DQN.load`` should see, before it loads the saved ones)
    :param cost_threshold: ``None`` (default), or with ``prior_temperature > 0`` a probability in ``(0, 1)``: adds a
        safety critic (:class:`~sb3_gpt.prior_q.PriorQNetwork`), a head estimating each action's discounted
        probability of ending the episode in a collision, trained by :class:`~sb3_gpt.DQfD`'s loop, and the policy
        acts only among the actions whose estimate is within this bound (the least risky one where none is)
    :param cost_gamma: the safety critic's discount per decision, in ``(0, 1)`` (default 0.9: about 10 decisions)
    :param cost_lr_scale: the safety critic's learning rate is this times the algorithm's (default 10: a linear
        probe of rare events, at the small learning rates that keep a pretrained Q head; finite, ``> 0``)
    :param torch_compile: compile both Q-networks with ``torch.compile`` (``nn.Module.compile``). On CPU it makes
        gradient steps and ``predict`` faster after a long compilation on first use (PyTorch caches it on disk), so
        it pays in long runs only (``docs/benchmarks.md`` says how long); needs a C++ compiler. The
        compiled graphs of all the models in a process count against one ``torch._dynamo.config.recompile_limit``
        (each model makes several: batch sizes, grad modes); past it, PyTorch warns and runs the rest uncompiled
    :param net_arch: must be ``None`` or ``[]``: the Q head is a single Linear
    :param activation_fn: unused (no hidden layers); kept for SB3's constructor signature
    :param normalize_images: unused for these observations; kept for SB3's constructor signature
    :param optimizer_class: the optimizer (``th.optim.Adam`` by default)
    :param optimizer_kwargs: extra optimizer arguments, excluding the learning rate. Adam and AdamW are built with
        ``fused=True`` unless these give ``fused`` or ``foreach``
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        gpt_checkpoint: str | os.PathLike[str] | None = None,
        gpt_config: GPTConfig | dict[str, Any] | None = None,
        backbone_lr_scale: float = 1.0,
        freeze_backbone: bool = False,
        cache_features: bool = True,
        feature_cache_size: int = DEFAULT_CAPACITY,
        q_init_scale: float = 1.0,
        q_init_offset: float = 0.0,
        prior_temperature: float = 0.0,
        cost_threshold: float | None = None,
        cost_gamma: float = 0.9,
        cost_lr_scale: float = 10.0,
        torch_compile: bool = False,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ) -> None:
        if net_arch:
            raise ValueError(f"GPTQPolicy needs net_arch=[] (the Q head is one Linear), got {net_arch}")
        # NaN compares False with everything, so each check asks for what is allowed rather than against it
        if not (math.isfinite(backbone_lr_scale) and backbone_lr_scale >= 0):
            raise ValueError(f"backbone_lr_scale must be a finite number >= 0, got {backbone_lr_scale}")
        if not (math.isfinite(q_init_scale) and q_init_scale > 0):
            raise ValueError(
                f"q_init_scale must be a finite number > 0 (it must keep the greedy action), got {q_init_scale}"
            )
        if not math.isfinite(q_init_offset):
            raise ValueError(f"q_init_offset must be a finite number, got {q_init_offset}")
        if not (math.isfinite(prior_temperature) and prior_temperature >= 0):
            raise ValueError(f"prior_temperature must be a finite number >= 0, got {prior_temperature}")
        if cost_threshold is not None:
            if not 0.0 < cost_threshold < 1.0:
                raise ValueError(f"cost_threshold must be None or a probability in (0, 1), got {cost_threshold}")
            if prior_temperature == 0:
                raise ValueError("cost_threshold (the safety critic) needs prior_temperature > 0: it is part of the "
                                 "regularised Q-network that sb3_gpt.DQfD trains")
        if not 0.0 < cost_gamma < 1.0:
            raise ValueError(f"cost_gamma must be in (0, 1), got {cost_gamma}")
        if not (math.isfinite(cost_lr_scale) and cost_lr_scale > 0):
            raise ValueError(f"cost_lr_scale must be a finite number > 0, got {cost_lr_scale}")
        config, pretrained = _resolve_architecture(gpt_checkpoint, gpt_config, observation_space, action_space)
        # read by _build, which DQNPolicy.__init__ calls
        self.gpt_checkpoint = None if gpt_checkpoint is None else str(gpt_checkpoint)
        self.gpt_config = config
        self.backbone_lr_scale = float(backbone_lr_scale)
        self.freeze_backbone = freeze_backbone
        if not isinstance(feature_cache_size, int) or isinstance(feature_cache_size, bool) or feature_cache_size < 1:
            raise ValueError(f"feature_cache_size must be a positive int, got {feature_cache_size!r}")
        self.cache_features, self.feature_cache_size = bool(cache_features), feature_cache_size
        self.q_init_scale, self.q_init_offset = float(q_init_scale), float(q_init_offset)
        self.prior_temperature = float(prior_temperature)
        self.cost_threshold = None if cost_threshold is None else float(cost_threshold)
        self.cost_gamma = float(cost_gamma)
        self.cost_lr_scale = float(cost_lr_scale)
        self.torch_compile = bool(torch_compile)
        self._pretrained_state = pretrained
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=[],
            activation_fn=activation_fn,
            features_extractor_class=GPTFeaturesExtractor,
            features_extractor_kwargs={"gpt_config": asdict(config)},
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
        )

    def _build(self, lr_schedule: Schedule) -> None:
        """Build both Q-networks (DQNPolicy), load the pretrained weights into the online one, resync the target,
        then make the optimizer with a backbone and a head parameter group."""
        super()._build(lr_schedule)
        if self._pretrained_state is not None:
            if isinstance(self.q_net, PriorQNetwork):
                load_prior(self.q_net, self._pretrained_state, self.q_init_offset)
            else:
                _load_pretrained(self.q_net, self._pretrained_state, self.q_init_scale, self.q_init_offset)
            self.q_net_target.load_state_dict(self.q_net.state_dict())
            self._pretrained_state = None
        backbone = self.q_net.features_extractor
        backbone.requires_grad_(not self.freeze_backbone)
        groups = [{"params": list(self.q_net.q_net.parameters()), "lr_scale": 1.0}]
        cost_head = getattr(self.q_net, "cost_head", None)  # the safety critic's
        if cost_head is not None:
            groups.append({"params": list(cost_head.parameters()), "lr_scale": self.cost_lr_scale})
        if not self.freeze_backbone:
            groups.insert(0, {"params": list(backbone.parameters()), "lr_scale": self.backbone_lr_scale})
        kwargs = dict(self.optimizer_kwargs)
        if self.optimizer_class in (th.optim.Adam, th.optim.AdamW) and not {"foreach", "fused"} & kwargs.keys():
            kwargs["fused"] = True  # one kernel per group instead of several per tensor (docs/benchmarks.md)
        self.optimizer = self.optimizer_class(groups, lr=lr_schedule(1), **kwargs)  # type: ignore[call-arg]
        self.optimizer.register_step_pre_hook(_apply_lr_scale)
        self.optimizer.register_step_post_hook(_remove_lr_scale)
        if self.torch_compile:  # in place: the parameter names (state dicts, checkpoints) stay the same
            self.q_net.compile()
            self.q_net_target.compile()
        elif self.freeze_backbone and self.cache_features:  # one cache: the target holds the same frozen weights
            cache = FeatureCache(self.feature_cache_size)
            self.q_net.features_extractor.feature_cache = cache
            self.q_net_target.features_extractor.feature_cache = cache

    def make_q_net(self) -> QNetwork:
        """SB3's ``QNetwork``, or with ``prior_temperature > 0`` a :class:`~sb3_gpt.prior_q.PriorQNetwork`."""
        if self.prior_temperature == 0:
            return super().make_q_net()
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        return PriorQNetwork(**net_args, prior_temperature=self.prior_temperature, gpt_config=self.gpt_config,
                             share_backbone=self.freeze_backbone, cost_threshold=self.cost_threshold,
                             cost_gamma=self.cost_gamma).to(self.device)

    def _predict(self, observation: th.Tensor, deterministic: bool = True) -> th.Tensor:
        """Greedy actions, as SB3's, under ``torch.inference_mode`` (no autograd bookkeeping at all)."""
        with th.inference_mode():
            return super()._predict(observation, deterministic)

    def set_training_mode(self, mode: bool) -> None:
        """SB3 calls this before every ``predict`` and every gradient step, and ``nn.Module.train`` walks every
        submodule: do it only when the mode changes (docs/benchmarks.md, "Scale", has the profile).

        With a prior (``prior_temperature > 0``), the first switch to training mode warns unless :class:`DQfD`, whose
        loop has the soft target, set ``soft_target_loop``: SB3's own ``DQN.train`` would fit the scores as plain
        Q-values."""
        if mode and self.prior_temperature > 0 and not getattr(self, "soft_target_loop", False):
            warnings.warn("GPTQPolicy(prior_temperature > 0) trained by a loop without the soft target (e.g. SB3's "
                          "DQN): it fits Q + beta log pi0 as plain Q-values. Train it with sb3_gpt.DQfD "
                          "(margin_weight=0.0 for no margin loss)", stacklevel=2)
            self.soft_target_loop = True  # once
        if self.training != mode or self.q_net.training != mode:
            super().set_training_mode(mode)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        del data["features_extractor_class"], data["features_extractor_kwargs"]  # fixed by this class
        data.update(
            gpt_checkpoint=None,  # the state dict saved with these parameters holds the weights
            gpt_config=asdict(self.gpt_config),
            backbone_lr_scale=self.backbone_lr_scale,
            freeze_backbone=self.freeze_backbone,
            cache_features=self.cache_features,
            feature_cache_size=self.feature_cache_size,
            q_init_scale=self.q_init_scale,
            q_init_offset=self.q_init_offset,
            prior_temperature=self.prior_temperature,
            cost_threshold=self.cost_threshold,
            cost_gamma=self.cost_gamma,
            cost_lr_scale=self.cost_lr_scale,
            torch_compile=self.torch_compile,
        )
        return data


def gpt_policy_kwargs(checkpoint: str | os.PathLike[str], **kwargs: Any) -> dict[str, Any]:
    """``policy_kwargs`` for ``DQN("GPTQPolicy", ...)`` from a checkpoint, with its architecture included.

    Loads the checkpoint once, so that a damaged one (unreadable, non-finite weights) raises here, for the new
    agent these kwargs are for. Because the architecture is in the kwargs (which SB3 saves in the model zip),
    ``DQN.load`` can rebuild the policy later when the checkpoint directory is gone, damaged or overwritten.

    :param checkpoint: a checkpoint directory
    :param kwargs: other :class:`GPTQPolicy` arguments (``backbone_lr_scale``, ``freeze_backbone``, ...)
    :return: ``{"gpt_checkpoint": absolute path, "gpt_config": dict, **kwargs}``
    :raises CheckpointError: if the checkpoint cannot be loaded
    """
    model, _ = load_checkpoint(checkpoint)
    return {"gpt_checkpoint": str(Path(checkpoint).resolve()), "gpt_config": asdict(model.config), **kwargs}


def as_gpt_config(config: GPTConfig | dict[str, Any]) -> GPTConfig:
    """:return: ``config`` as a :class:`GPTConfig` (from itself or a dict of its fields)"""
    if isinstance(config, GPTConfig):
        return config
    if isinstance(config, dict):
        return GPTConfig(**config)
    raise TypeError(f"gpt_config must be a GPTConfig or a dict, got {type(config).__name__}")


def _resolve_architecture(
    checkpoint: str | os.PathLike[str] | None,
    gpt_config: GPTConfig | dict[str, Any] | None,
    observation_space: spaces.Space,
    action_space: spaces.Space,
) -> tuple[GPTConfig, dict[str, th.Tensor] | None]:
    """:return: ``(config with dropout 0, pretrained GPT state dict or None)``

    With ``gpt_config``, a checkpoint that is missing, unreadable or of another architecture is not needed: the
    policy is built from ``gpt_config`` with fresh weights, with a warning (``DQN.load`` then puts the saved weights
    in). Without it, the checkpoint must load.
    """
    config = None if gpt_config is None else replace(as_gpt_config(gpt_config), dropout=0.0)
    if checkpoint is not None and config is None:
        try:
            model, _ = load_checkpoint(checkpoint, observation_space, action_space)
        except FileNotFoundError as e:
            raise FileNotFoundError(
                f"{e}. Restore it, or (when loading a saved DQN) pass custom_objects={{'policy_kwargs': ...}}"
                " with a 'gpt_config'; create models with policy_kwargs=sb3_gpt.gpt_policy_kwargs(path) so the"
                " architecture is saved with them."
            ) from e
        return replace(model.config, dropout=0.0), model.state_dict()
    if checkpoint is not None:
        state, why = _checkpoint_state(checkpoint, config, observation_space, action_space)
        if state is not None:
            return config, state
        warnings.warn(
            f"GPT checkpoint {checkpoint} {why}: building the architecture from gpt_config with fresh weights. "
            "Right inside DQN.load (the saved weights replace them); for a new agent the pretrained prior is not "
            "used: restore the checkpoint, or call gpt_policy_kwargs(path) again for the one there now.",
            stacklevel=3,
        )
    if config is None:
        config = _default_config(observation_space, action_space)
    check_spaces(config, observation_space, action_space, where="gpt_config")
    return config, None


def _checkpoint_state(
    checkpoint: str | os.PathLike[str], config: GPTConfig, observation_space: spaces.Space, action_space: spaces.Space
) -> tuple[dict[str, th.Tensor] | None, str]:
    """:return: ``(the checkpoint's GPT state dict, "")`` if it loads and is of architecture ``config``, else
    ``(None, why not)``. The spaces are checked as by :func:`load_checkpoint` once the architecture matches (the
    architecture decides which spaces fit), so a ``ValueError`` about them is raised, not returned."""
    try:
        found = replace(read_checkpoint_config(checkpoint)["gpt_config"], dropout=0.0)
        if found != config:
            return None, f"does not match gpt_config (the checkpoint has {found}, gpt_config is {config})"
        model, _ = load_checkpoint(checkpoint, observation_space, action_space)
    except FileNotFoundError as e:
        return None, f"is unreadable: {e}" if Path(checkpoint).exists() else "not found"
    except (CheckpointError, OSError) as e:  # corrupt, truncated, not ours, or not readable by this user
        return None, f"is unreadable: {e}"
    return model.state_dict(), ""


def _default_config(observation_space: spaces.Space, action_space: spaces.Space) -> GPTConfig:
    """A :class:`GPTConfig` with default widths sized from ``Box(N, F)`` / ``Box(K, N, F)`` and ``Discrete(A)``."""
    shape = getattr(observation_space, "shape", None) or ()
    if not isinstance(observation_space, spaces.Box) or len(shape) not in (2, 3):
        raise ValueError(f"GPTQPolicy needs a Box(N, F) or Box(K, N, F) observation space, got {observation_space}")
    if not isinstance(action_space, spaces.Discrete):
        raise ValueError(f"GPTQPolicy needs a Discrete action space, got {action_space}")
    k = shape[0] if len(shape) == 3 else 1
    return GPTConfig(n_entities=shape[-2], n_features=shape[-1], n_actions=int(action_space.n), context_length=k)


def _load_pretrained(q_net: QNetwork, gpt_state: dict[str, th.Tensor], q_scale: float = 1.0,
                     q_offset: float = 0.0) -> None:
    """Copy a GPT state dict into a Q-network: ``backbone.*`` into the extractor, the action head into the Q head
    as ``Q = q_scale * logits + q_offset`` (any ``q_scale > 0`` keeps the greedy action).

    The optional next-observation head has no counterpart and is dropped.
    """
    state = {f"features_extractor.{k}": v for k, v in gpt_state.items() if k.startswith("backbone.")}
    state["q_net.0.weight"] = q_scale * gpt_state["action_head.weight"]
    state["q_net.0.bias"] = q_scale * gpt_state["action_head.bias"] + q_offset
    q_net.load_state_dict(state, strict=True)


def _apply_lr_scale(optimizer: th.optim.Optimizer, args: Any, kwargs: Any) -> None:
    """Step pre-hook: multiply each group's lr (as set by SB3) by its ``lr_scale`` for this step."""
    for group in optimizer.param_groups:
        group["unscaled_lr"] = group["lr"]
        group["lr"] = group["lr"] * group.get("lr_scale", 1.0)


def _remove_lr_scale(optimizer: th.optim.Optimizer, args: Any, kwargs: Any) -> None:
    """Step post-hook: put back the lr SB3 set, so ``param_groups`` always shows (and logs) the schedule's lr."""
    for group in optimizer.param_groups:
        group["lr"] = group.pop("unscaled_lr", group["lr"])
