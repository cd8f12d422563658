"""``DQfD``: SB3's DQN plus the large-margin demonstration loss of Deep Q-learning from Demonstrations.

Fine-tuning a behaviour-cloned Q-network with plain DQN overwrites the prior within a few thousand steps: the
pretrained head's logits are not action values, and the first TD updates reorder the actions everywhere (measured
in ``docs/results.md``). DQfD (Hester et al., AAAI 2018) keeps the demonstrator's ranking where it has data while
TD learning improves the values: every gradient step adds, on a batch of demonstrated ``(observation, action)``
pairs, the supervised loss

    J_E = mean over the batch of [ max_a (Q(s, a) + margin * [a != a_E]) - Q(s, a_E) ]

which is zero once the demonstrated action ``a_E`` beats every other action by ``margin``. The total loss is SB3's
Huber TD loss on the replay batch (``huber_delta`` sets where it turns linear) plus ``margin_weight * J_E``.
As in DQfD the TD target is Double DQN's
(``double_q``: the online network picks the next action, the target network values it), which curbs the
overestimation that plain max targets feed into the greedy policy. Unlike the full DQfD this keeps SB3's uniform
replay (no prioritised replay, no dueling head, no demonstration-only pre-phase) and puts no TD loss on the
demonstrations: their pairs need not be transitions the agent took (e.g. a demonstrator's labels of the states
the agent visited, as DAgger collects them).

With a ``VecNormalize`` env the demonstrations are given raw and normalised with its current statistics each time
a batch of them is sampled, as SB3's replay buffer normalises its batches.

The demonstrations are not saved with the model (a large array, and the data is the caller's): a loaded
``DQfD`` trains without the margin loss until :meth:`DQfD.set_demonstrations` is called again. The demonstration
batches are drawn from a generator of the model's own, seeded by ``seed`` / :meth:`DQfD.set_random_seed`, not from
numpy's global one (which SB3's replay buffer and exploration draw from).

With ``GPTQPolicy(prior_temperature > 0)`` (Q-learning regularised toward the frozen clone, :mod:`sb3_gpt.prior_q`)
the loop computes that method's soft target instead of the Double DQN one, and puts the TD loss on ``Q`` rather
than on the score the policy acts on; ``margin_weight = 0.0`` then gives the regularised method alone.
With ``cost_threshold`` as well (the safety critic of :mod:`sb3_gpt.prior_q`) it also fits the cost head, by its own
TD target (one-step transitions only) under a cross-entropy loss added to the TD loss: a transition ends in a
collision when it ends the episode (terminated, not truncated) with a negative reward, which holds for this
project's env (an arrival's reward carries its positive bonus) and must hold for another env it is used with.

:meth:`DQfD.train` is SB3's ``DQN.train`` loop with the two changes written into it: SB3 computes the TD loss
inside its loop, with no method to override for the target or the loss, so the loop is copied. The copy is that of
SB3 2.7 to 2.9 (the versions ``pyproject.toml`` allows); ``tests/sb3_gpt/test_dqfd.py`` checks that with
``margin_weight = 0`` it gives SB3's losses and parameters, step for step (and with ``double_q`` SB3's loop with a
Double DQN target).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np
import torch as th
from stable_baselines3 import DQN
from torch.nn import functional as F

from sb3_gpt.prior_q import PriorQNetwork


class DQfD(DQN):
    """DQN with DQfD's large-margin loss on demonstrations. See the module docstring.

    :param demonstrations: ``(observations, actions)``: observations shaped ``(M, *observation_space.shape)``,
        integer actions ``(M,)`` in the action space; ``None`` trains as plain DQN until
        :meth:`set_demonstrations`
    :param margin: the margin ``l`` by which the demonstrated action must beat the others (DQfD: 0.8)
    :param margin_weight: ``lambda``, the weight of the margin loss against the TD loss (DQfD: 1.0)
    :param demo_batch_size: demonstrated pairs per gradient step (default: the replay ``batch_size``)
    :param double_q: Double DQN's TD target (DQfD's); ``False`` keeps SB3's ``max`` over the target network
    :param huber_delta: where the TD loss turns from squared to linear (SB3's Huber loss: 1.0; ``math.inf``: the
        squared error). Past ``delta`` every TD error pulls with the same force, so a terminal penalty much larger
        than ``delta`` (a collision's ``-reward.collision``) is learned at the rate of a small one: set it to the
        scale of the largest reward
    :param kwargs: everything else, as :class:`stable_baselines3.DQN` takes it
    """

    def __init__(self, policy: Any, env: Any, demonstrations: tuple[np.ndarray, np.ndarray] | None = None,
                 margin: float = 0.8, margin_weight: float = 1.0, demo_batch_size: int | None = None,
                 double_q: bool = True, huber_delta: float = 1.0, **kwargs: Any) -> None:
        if not margin > 0:
            raise ValueError(f"margin must be > 0, got {margin}")
        if margin_weight < 0:
            raise ValueError(f"margin_weight must be >= 0, got {margin_weight}")
        if demo_batch_size is not None and demo_batch_size < 1:
            raise ValueError(f"demo_batch_size must be >= 1, got {demo_batch_size}")
        self.margin, self.margin_weight, self.demo_batch_size = float(margin), float(margin_weight), demo_batch_size
        if not huber_delta > 0:  # also refuses NaN
            raise ValueError(f"huber_delta must be > 0 (math.inf: the squared error), got {huber_delta}")
        self.double_q = bool(double_q)
        self.huber_delta = float(huber_delta)
        self._demo_obs: th.Tensor | None = None
        self._demo_actions: th.Tensor | None = None
        self._demo_rng = np.random.default_rng()  # seeded by set_random_seed (SB3 calls it with `seed` on setup)
        super().__init__(policy, env, **kwargs)
        if demonstrations is not None:
            self.set_demonstrations(*demonstrations)

    def _setup_model(self) -> None:
        super()._setup_model()
        n_steps = max(int(getattr(self, "n_steps", 1) or 1), int(self.replay_buffer_kwargs.get("n_steps", 1)))
        if isinstance(self.q_net, PriorQNetwork) and n_steps > 1:
            warnings.warn(
                f"n-step returns (n = {n_steps}) with prior_temperature: the soft target charges the KL term once "
                f"every {n_steps} steps (the in-between steps' rewards enter as they are), so the regularisation is "
                f"about prior_temperature / {n_steps} per step; use n_steps=1 for the exact objective", stacklevel=2)
        if isinstance(self.q_net, PriorQNetwork):
            self.policy.soft_target_loop = True  # GPTQPolicy warns when something else trains a prior
        if getattr(self.q_net, "cost_head", None) is not None and n_steps > 1:
            raise ValueError(f"the safety critic (cost_threshold) learns from one-step transitions; got n_steps = "
                             f"{n_steps}: use n_steps=1")

    def set_demonstrations(self, observations: np.ndarray, actions: np.ndarray) -> None:
        """Use these ``(observation, action)`` pairs for the margin loss (replacing any earlier ones).

        Observations are raw, as the env returns them before any ``VecNormalize``: with one, each sampled batch is
        normalised with its statistics at that gradient step, as the replay batches are.
        """
        obs = np.asarray(observations, dtype=np.float32)
        acts = np.asarray(actions)
        shape, n_actions = self.observation_space.shape, int(self.action_space.n)
        if obs.ndim != len(shape) + 1 or obs.shape[1:] != shape:
            raise ValueError(f"demonstration observations of shape {obs.shape}; expected (M, *{shape})")
        if acts.shape != (len(obs),) or not np.issubdtype(acts.dtype, np.integer):
            raise ValueError(f"demonstration actions must be ({len(obs)},) integers, got {acts.dtype} {acts.shape}")
        if len(obs) == 0:
            raise ValueError("no demonstrations: pass at least one (observation, action) pair")
        if acts.min() < 0 or acts.max() >= n_actions:
            raise ValueError(f"demonstration actions in [{acts.min()}, {acts.max()}]; expected 0..{n_actions - 1}")
        self._demo_obs = th.as_tensor(obs, device=self.device)
        self._demo_actions = th.as_tensor(acts, dtype=th.long, device=self.device)

    def set_random_seed(self, seed: int | None = None) -> None:
        """SB3's seeding (Python, numpy's global generator, torch, the env, the action space), and the generator
        the demonstration batches are drawn from."""
        super().set_random_seed(seed)
        if seed is not None:
            self._demo_rng = np.random.default_rng(seed)

    def margin_loss(self, observations: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """``J_E`` of the module docstring on one batch of observations as the Q-network sees them (normalised, with
        ``VecNormalize``) and ``(B,)`` long actions."""
        return self._margin_loss_of(self.q_net(observations), actions)

    def _margin_loss_of(self, q: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """``J_E`` from the Q-values ``(B, A)`` of the demonstrated observations."""
        margins = th.full_like(q, self.margin)
        margins.scatter_(1, actions[:, None], 0.0)
        return ((q + margins).max(dim=1).values - q.gather(1, actions[:, None]).squeeze(1)).mean()

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """SB3's ``DQN.train`` (Huber loss, clipping, logging) with the Double DQN target and the margin loss (see
        the module docstring for why it is a copy).

        The replay batch and the demonstration batch go through the online network in one forward pass."""
        use_demos = self._demo_obs is not None and self.margin_weight > 0.0
        soft = isinstance(self.q_net, PriorQNetwork)
        safety = soft and self.q_net.cost_head is not None
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        demo_batch = self.demo_batch_size or batch_size
        td_losses, margin_losses, cost_losses = [], [], []
        # SB3 clips the policy's parameters, of which only the optimizer's get gradients: the same clipping, without
        # walking every module (the target network, a frozen backbone) at every step
        trained = [p for group in self.policy.optimizer.param_groups for p in group["params"]]
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            # For n-step replay, discount factor is gamma**n_steps (when no early termination)
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
            with th.no_grad():
                if safety:  # the soft value as below, and the safety critic's target from the same forward pass
                    next_q, next_log_prior, next_cost_logits = self.q_net_target.q_log_prior_and_cost(
                        replay_data.next_observations)
                    next_scores = next_q + self.q_net_target.prior_temperature * next_log_prior
                    next_q_values = self.q_net_target.soft_value_of(next_scores)
                    next_cost = th.sigmoid(next_cost_logits).gather(
                        1, self.q_net_target.greedy_actions(next_scores, next_cost_logits))
                    # a collision ends the episode with a negative reward; an arrival's is positive (its bonus)
                    collided = replay_data.dones * (replay_data.rewards < 0).float()
                    cost_target = collided + (1 - replay_data.dones) * self.q_net.cost_gamma * next_cost
                elif soft:  # regularised toward a prior (sb3_gpt.prior_q): the soft value, V = beta logsumexp
                    next_q_values = self.q_net_target.soft_value(replay_data.next_observations)
                elif self.double_q:  # the online network picks the next action, the target network values it
                    next_actions = self.q_net(replay_data.next_observations).argmax(dim=1, keepdim=True)
                    next_q_values = self.q_net_target(replay_data.next_observations).gather(1, next_actions)
                else:  # SB3's: the greedy value of the target network
                    next_q_values = self.q_net_target(replay_data.next_observations).max(dim=1, keepdim=True).values
                target_q_values = replay_data.rewards + (1 - replay_data.dones) * discounts * next_q_values
            observations, n_replay = replay_data.observations, len(replay_data.actions)
            if use_demos:
                picks = th.as_tensor(self._demo_rng.integers(0, len(self._demo_actions), demo_batch),
                                     device=self.device)
                observations = th.cat([observations, self._normalize_demo_obs(self._demo_obs[picks])])
            if soft:  # the TD loss is on Q; acting and the margin loss read the score, Q + beta log pi0
                q, log_prior, cost_logits = self.q_net.q_log_prior_and_cost(observations)
                q_values, td_q = q + self.q_net.prior_temperature * log_prior, q
            else:
                q_values = td_q = self.q_net(observations)
            current_q_values = th.gather(td_q[:n_replay], dim=1, index=replay_data.actions.long())
            loss = td_loss = self._td_loss(current_q_values, target_q_values)
            td_losses.append(td_loss.item())
            if safety:  # cross-entropy of C(s, a) against its one-step target, on the replay batch
                cost_loss = F.binary_cross_entropy_with_logits(
                    th.gather(cost_logits[:n_replay], dim=1, index=replay_data.actions.long()), cost_target)
                loss = loss + cost_loss
                cost_losses.append(cost_loss.item())
            if use_demos:
                demo_loss = self._margin_loss_of(q_values[n_replay:], self._demo_actions[picks])
                loss = loss + self.margin_weight * demo_loss
                margin_losses.append(demo_loss.item())
            self.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(trained, self.max_grad_norm)
            self.policy.optimizer.step()
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", np.mean(td_losses))
        if margin_losses:
            self.logger.record("train/margin_loss", np.mean(margin_losses))
        if cost_losses:
            self.logger.record("train/cost_loss", np.mean(cost_losses))

    def _td_loss(self, current: th.Tensor, target: th.Tensor) -> th.Tensor:
        """The TD loss with :attr:`huber_delta`; at 1.0 SB3's own call, so the default stays SB3's bit for bit."""
        if self.huber_delta == 1.0:
            return F.smooth_l1_loss(current, target)
        if math.isinf(self.huber_delta):
            return F.mse_loss(current, target)
        return F.huber_loss(current, target, delta=self.huber_delta)

    def _normalize_demo_obs(self, observations: th.Tensor) -> th.Tensor:
        """Demonstrations are kept raw; with ``VecNormalize`` the replay batches are normalised with its current
        statistics, so the margin loss must see the demonstrations normalised the same way (as SB3's buffer
        does it: at sampling time, with the statistics of that moment)."""
        if self._vec_normalize_env is None:
            return observations
        normalized = self._vec_normalize_env.normalize_obs(observations.cpu().numpy())
        return th.as_tensor(normalized, dtype=th.float32, device=self.device)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_demo_obs", "_demo_actions", "_demo_rng"]
