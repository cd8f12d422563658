"""``PriorQNetwork``: the Q-network of Q-learning regularised toward a fixed prior policy (the behaviour clone).

Fine-tuning a cloned Q-network with DQN rewrites the clone's ranking of the actions wherever the TD updates reach,
whether or not the data there says the clone was wrong (measured in ``docs/results.md``). KL-regularised RL keeps
the prior as a separate, frozen term instead: it maximises the return minus ``beta`` times the KL divergence of
the policy from the prior ``pi0`` at every step, whose optimal policy is

    pi(a | s)  proportional to  pi0(a | s) * exp(Q(s, a) / beta)

with the soft Bellman equation (Haarnoja et al. 2017; with a prior policy: Galashov et al., ICLR 2019)

    Q(s, a) = r + gamma * V(s'),    V(s') = beta * log sum_a' pi0(a' | s') exp(Q(s', a') / beta).

This network computes ``score(s, a) = Q(s, a) + beta * log pi0(a | s)`` (:meth:`PriorQNetwork.forward`): its
argmax is the mode of ``pi`` (what SB3's greedy ``predict`` returns), and ``V = beta * logsumexp(score / beta)``.
The Q head starts at zero, so before any update the greedy action is the prior's. Where the prior is sure
(``log pi0`` far apart), overriding it needs a large difference in ``Q``, that is, evidence in the data; where it
hesitates, a small difference does. ``beta -> 0`` is Q-learning; a large ``beta`` keeps the clone.

``pi0`` is a frozen copy of the pretrained GPT (backbone and action head), kept in the state dict so a saved model
carries its prior. With a frozen backbone the prior reads the same features as the Q head and costs one Linear;
otherwise it is a second backbone, evaluated without gradients. Non-deterministic ``predict`` (what SB3's DQN
calls to act while training, before its epsilon-greedy) samples ``pi``, so exploration concentrates where the
prior hesitates.

**Safety critic** (optional, ``cost_threshold``): a second Linear head on the same features estimates, per action,
``C(s, a)``, the discounted probability that the episode ends in a collision (discount ``cost_gamma`` per decision;
Srinivasan et al. 2020, "Learning to be Safe"; Bharadhwaj et al., ICLR 2021). It is fitted by its own TD rule,
``C(s, a) = c + (1 - c) * (1 - done) * cost_gamma * C(s', a')`` with ``c`` 1 for a transition that ends in a
collision and ``a'`` the action the policy takes at ``s'``, under a cross-entropy loss, so its targets stay in
[0, 1] whatever the reward's scale. Acting (greedy or sampled) is restricted to the actions with ``C <= threshold``;
where none is, the action of the least ``C``. The Q-values and their soft target are those of the unrestricted
policy, and the cost head reads the features without moving them (its gradient stops there).
"""

from __future__ import annotations

import math
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.dqn.policies import QNetwork
from torch import nn

from sb3_gpt.model import GPTBackbone, GPTConfig

COST_INIT_PROBABILITY = 0.01  # the safety critic starts at this C for every action: nothing is masked at first


class PriorQNetwork(QNetwork):
    """SB3's ``QNetwork`` (features extractor, one Linear Q head) plus a frozen prior policy; see the module
    docstring.

    :param prior_temperature: ``beta > 0``, in the units of the env's rewards
    :param gpt_config: the prior's architecture (that of the features extractor's backbone)
    :param share_backbone: the prior reads the features extractor's output (right when that backbone is frozen)
    :param cost_threshold: ``None`` (default): no safety critic; a number in ``(0, 1)``: the safety critic's bound
        on ``C(s, a)`` for the actions the policy may take (see the module docstring)
    :param cost_gamma: the safety critic's discount per decision, in ``(0, 1)``: it looks about
        ``1 / (1 - cost_gamma)`` decisions ahead
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Discrete,
                 features_extractor: BaseFeaturesExtractor, features_dim: int, *, prior_temperature: float,
                 gpt_config: GPTConfig, share_backbone: bool, cost_threshold: float | None = None,
                 cost_gamma: float = 0.9, **kwargs: Any) -> None:
        super().__init__(observation_space, action_space, features_extractor, features_dim, **kwargs)
        if not prior_temperature > 0:
            raise ValueError(f"prior_temperature must be > 0, got {prior_temperature}")
        if cost_threshold is not None and not 0.0 < cost_threshold < 1.0:
            raise ValueError(f"cost_threshold must be None or a probability in (0, 1), got {cost_threshold}")
        if not 0.0 < cost_gamma < 1.0:
            raise ValueError(f"cost_gamma must be in (0, 1), got {cost_gamma}")
        self.prior_temperature = float(prior_temperature)
        self.gpt_config = gpt_config
        self.share_backbone = bool(share_backbone)
        self.prior_backbone = None if share_backbone else GPTBackbone(gpt_config)
        self.prior_head = nn.Linear(features_dim, int(action_space.n))
        for module in (self.prior_backbone, self.prior_head):
            if module is not None:
                module.requires_grad_(False)
        self.cost_threshold = None if cost_threshold is None else float(cost_threshold)
        self.cost_gamma = float(cost_gamma)
        self.cost_head: nn.Linear | None = None
        if self.cost_threshold is not None:
            self.cost_head = nn.Linear(features_dim, int(action_space.n))
            with th.no_grad():
                self.cost_head.weight.zero_()
                self.cost_head.bias.fill_(math.log(COST_INIT_PROBABILITY / (1.0 - COST_INIT_PROBABILITY)))

    def q_log_prior_and_cost(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        """:return: ``(Q(s, .), log pi0(. | s), the safety critic's logits of C(s, .) or None)``, each ``(B, A)``;
        no gradient flows into the prior, nor from the cost head into the features"""
        features = self.extract_features(obs, self.features_extractor)
        if self.share_backbone:
            prior_features = features.detach()
        else:
            with th.no_grad():
                prior_features = self.prior_backbone(obs.float(), last_only=True)[:, 0]
        with th.no_grad():
            log_prior = th.log_softmax(self.prior_head(prior_features), dim=1)
        cost_logits = None if self.cost_head is None else self.cost_head(features.detach())
        return self.q_net(features), log_prior, cost_logits

    def q_and_log_prior(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """:return: ``(Q(s, .), log pi0(. | s))``, each ``(B, A)``; no gradient flows into the prior"""
        q, log_prior, _ = self.q_log_prior_and_cost(obs)
        return q, log_prior

    def forward(self, obs: th.Tensor) -> th.Tensor:
        """:return: ``score = Q + beta * log pi0``, ``(B, A)``: what the TD target reads, and acting where no
        safety critic restricts it"""
        q, log_prior = self.q_and_log_prior(obs)
        return q + self.prior_temperature * log_prior

    def restricted_actions(self, scores: th.Tensor, cost_logits: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The safety critic's restriction of acting.

        :return: ``(scores with -inf at the actions whose C exceeds the threshold, (B,) bool: rows where no action
            is within it)``; in those rows every score is -inf and the action is the least ``C``'s
        """
        if self.cost_threshold is None:
            raise RuntimeError("this network has no safety critic (cost_threshold=None): nothing restricts acting")
        allowed = th.sigmoid(cost_logits) <= self.cost_threshold
        return scores.masked_fill(~allowed, float("-inf")), ~allowed.any(dim=1)

    def greedy_actions(self, scores: th.Tensor, cost_logits: th.Tensor | None) -> th.Tensor:
        """:return: ``(B, 1)`` long: the policy's greedy action for these scores (and costs, with a safety critic)"""
        if cost_logits is None:
            return scores.argmax(dim=1, keepdim=True)
        restricted, none_allowed = self.restricted_actions(scores, cost_logits)
        return th.where(none_allowed[:, None], cost_logits.argmin(dim=1, keepdim=True),
                        restricted.argmax(dim=1, keepdim=True))

    def soft_value(self, obs: th.Tensor) -> th.Tensor:
        """:return: ``V(s) = beta * logsumexp(score / beta)``, ``(B, 1)``"""
        return self.soft_value_of(self(obs))

    def soft_value_of(self, scores: th.Tensor) -> th.Tensor:
        """:return: ``beta * logsumexp(scores / beta)``, ``(B, 1)``, from scores already computed (``(B, A)``)"""
        beta = self.prior_temperature
        return beta * th.logsumexp(scores / beta, dim=1, keepdim=True)

    def _predict(self, observation: th.Tensor, deterministic: bool = True) -> th.Tensor:
        """The mode of ``pi`` (deterministic), else a sample of it; with a safety critic, among the allowed
        actions."""
        q, log_prior, cost_logits = self.q_log_prior_and_cost(observation)
        scores = q + self.prior_temperature * log_prior
        if deterministic:
            return self.greedy_actions(scores, cost_logits).reshape(-1)
        if cost_logits is None:
            return th.distributions.Categorical(logits=scores / self.prior_temperature).sample().reshape(-1)
        restricted, none_allowed = self.restricted_actions(scores, cost_logits)
        restricted = th.where(none_allowed[:, None], scores, restricted)  # any finite logits: replaced below
        sampled = th.distributions.Categorical(logits=restricted / self.prior_temperature).sample()
        return th.where(none_allowed, cost_logits.argmin(dim=1), sampled).reshape(-1)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(prior_temperature=self.prior_temperature, gpt_config=self.gpt_config,
                    share_backbone=self.share_backbone, cost_threshold=self.cost_threshold, cost_gamma=self.cost_gamma)
        return data


def load_prior(q_net: PriorQNetwork, gpt_state: dict[str, th.Tensor], q_offset: float) -> None:
    """Put a pretrained GPT's weights into ``q_net``: the backbone into the features extractor (and into the prior's
    own backbone, if any), the action head into the prior's head; the Q head starts at ``Q = q_offset`` for every
    action, so the greedy action is the prior's."""
    backbone = {k.removeprefix("backbone."): v for k, v in gpt_state.items() if k.startswith("backbone.")}
    q_net.features_extractor.backbone.load_state_dict(backbone, strict=True)
    if q_net.prior_backbone is not None:
        q_net.prior_backbone.load_state_dict(backbone, strict=True)
    q_net.prior_head.load_state_dict({"weight": gpt_state["action_head.weight"], "bias": gpt_state["action_head.bias"]},
                                     strict=True)
    head = q_net.q_net[0]
    with th.no_grad():
        head.weight.zero_()
        head.bias.fill_(q_offset)
