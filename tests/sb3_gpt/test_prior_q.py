"""sb3_gpt.prior_q: Q-learning regularised toward the frozen clone (GPTQPolicy(prior_temperature=beta) + DQfD)."""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import DQN

from sb3_gpt import DQfD, gpt_policy_kwargs, load_checkpoint
from sb3_gpt.prior_q import PriorQNetwork

SMALL_DQN: dict[str, Any] = {"buffer_size": 1_000, "learning_starts": 50, "batch_size": 16, "train_freq": 4}


def _model(make_env, checkpoint: Path, beta: float, freeze: bool, **kwargs: Any) -> DQfD:
    policy_kwargs = gpt_policy_kwargs(checkpoint, prior_temperature=beta, freeze_backbone=freeze, q_init_offset=0.5)
    return DQfD("GPTQPolicy", make_env(3), policy_kwargs=policy_kwargs, margin_weight=0.0, seed=0, **SMALL_DQN,
                **kwargs)


@pytest.mark.parametrize("freeze", [True, False])
def test_before_any_update_it_acts_as_the_clone_and_its_q_is_the_offset(
    make_env, pretrained_checkpoint: Path, random_observations, freeze: bool
) -> None:
    gpt, _ = load_checkpoint(pretrained_checkpoint)
    model = _model(make_env, pretrained_checkpoint, beta=0.3, freeze=freeze)
    assert isinstance(model.q_net, PriorQNetwork) and isinstance(model.q_net_target, PriorQNetwork)
    assert (model.q_net.prior_backbone is None) == freeze
    obs = random_observations(np.random.default_rng(5), 400, history=3)
    with torch.no_grad():
        logits = gpt(torch.from_numpy(obs))[:, -1]
        q, log_prior = model.q_net.q_and_log_prior(torch.from_numpy(obs))
    actions, _ = model.predict(obs, deterministic=True)
    assert len(np.unique(actions)) > 1
    np.testing.assert_array_equal(actions, logits.argmax(-1).numpy())
    torch.testing.assert_close(log_prior, torch.log_softmax(logits, -1))
    torch.testing.assert_close(q, torch.full_like(q, 0.5))


def test_the_soft_value_is_beta_logsumexp_of_the_prior_weighted_q(make_env, pretrained_checkpoint: Path,
                                                                   random_observations) -> None:
    beta = 0.7
    model = _model(make_env, pretrained_checkpoint, beta=beta, freeze=False)
    obs = torch.from_numpy(random_observations(np.random.default_rng(6), 8, history=3))
    with torch.no_grad():
        model.q_net.q_net[0].weight.normal_()  # a Q that is not constant
        q, log_prior = model.q_net.q_and_log_prior(obs)
        value = model.q_net.soft_value(obs)
    by_hand = beta * torch.log((log_prior.exp() * torch.exp(q / beta)).sum(1, keepdim=True))
    torch.testing.assert_close(value, by_hand)


@pytest.mark.parametrize("freeze", [True, False])
def test_training_moves_q_and_never_the_prior(make_env, pretrained_checkpoint: Path, freeze: bool) -> None:
    model = _model(make_env, pretrained_checkpoint, beta=0.3, freeze=freeze, learning_rate=1e-3)
    prior_before = {k: v.clone() for k, v in model.q_net.state_dict().items() if k.startswith("prior_")}
    backbone_before = {k: v.clone() for k, v in model.q_net.features_extractor.state_dict().items()}
    head_before = model.q_net.q_net[0].weight.clone()
    model.learn(400)
    after = model.q_net.state_dict()
    assert prior_before and all(torch.equal(v, after[k]) for k, v in prior_before.items())
    assert not torch.equal(head_before, model.q_net.q_net[0].weight)
    backbone_after = model.q_net.features_extractor.state_dict()
    assert all(torch.equal(v, backbone_after[k]) for k, v in backbone_before.items()) == freeze


def test_the_td_target_is_the_soft_value_of_the_target_network(make_env, pretrained_checkpoint: Path) -> None:
    """The TD loss DQfD.train logs is the Huber loss of Q(s, a) against r + gamma (1 - done) V_target(s'), the soft
    target, not SB3's (the max of the target network's scores)."""
    model = _model(make_env, pretrained_checkpoint, beta=5.0, freeze=False, learning_rate=1e-3)
    model.learn(200)  # fills the buffer, a few updates
    with torch.no_grad():
        model.q_net_target.q_net[0].weight.normal_(std=0.05)  # a target network unlike the online one
    batch = model.replay_buffer.sample(64)
    discounts = batch.discounts if batch.discounts is not None else model.gamma
    with torch.no_grad():
        q, _ = model.q_net.q_and_log_prior(batch.observations)
        taken = q.gather(1, batch.actions.long())
        next_scores = model.q_net_target(batch.next_observations)
        soft = batch.rewards + (1 - batch.dones) * discounts * 5.0 * torch.logsumexp(next_scores / 5.0, 1, True)
        hard = batch.rewards + (1 - batch.dones) * discounts * next_scores.max(1, keepdim=True).values
    model.replay_buffer.sample = lambda *args, **kwargs: batch  # train on exactly this batch
    model.train(gradient_steps=1, batch_size=64)
    logged = model.logger.name_to_value["train/loss"]
    assert logged == pytest.approx(torch.nn.functional.smooth_l1_loss(taken, soft).item(), rel=1e-5)
    assert (soft - hard).abs().mean() > 0.05  # the two targets differ here, so the check above tells them apart


def test_save_and_load_keep_the_prior_and_the_actions(make_env, pretrained_checkpoint: Path, random_observations,
                                                      tmp_path: Path) -> None:
    checkpoint = tmp_path / "gpt"
    shutil.copytree(pretrained_checkpoint, checkpoint)
    model = _model(make_env, checkpoint, beta=0.3, freeze=False, learning_rate=1e-3)
    model.learn(300)
    with torch.no_grad():
        model.q_net.prior_head.bias.add_(0.5)  # a prior the checkpoint does not hold: it must come from the zip
    model.save(tmp_path / "m.zip")
    shutil.rmtree(checkpoint)
    loaded = DQN.load(tmp_path / "m.zip", device="cpu")
    assert isinstance(loaded.q_net, PriorQNetwork) and loaded.policy.prior_temperature == 0.3
    obs = random_observations(np.random.default_rng(8), 200, history=3)
    with torch.no_grad():
        torch.testing.assert_close(loaded.q_net(torch.from_numpy(obs)), model.q_net(torch.from_numpy(obs)))


def test_non_deterministic_predict_samples_the_regularised_policy(make_env, pretrained_checkpoint: Path,
                                                                   random_observations) -> None:
    model = _model(make_env, pretrained_checkpoint, beta=2.0, freeze=True)
    obs = np.repeat(random_observations(np.random.default_rng(9), 1, history=3), 4000, axis=0)
    with torch.no_grad():
        model.q_net.q_net[0].bias.copy_(torch.tensor([0.0, 1.5, -1.0]))  # pi differs from the clone's pi0
        prior = torch.softmax(model.q_net.q_and_log_prior(torch.from_numpy(obs[:1]))[1], -1)[0].numpy()
        expected = torch.softmax(model.q_net(torch.from_numpy(obs[:1])) / 2.0, -1)[0].numpy()
    torch.manual_seed(1)
    actions = model.policy._predict(torch.from_numpy(obs), deterministic=False).numpy()
    shares = np.bincount(actions, minlength=len(expected)) / len(actions)
    np.testing.assert_allclose(shares, expected, atol=0.03)
    assert np.abs(expected - prior).max() > 0.1  # so sampling the clone instead would fail the check above


def test_bad_temperature_is_refused(make_env, pretrained_checkpoint: Path) -> None:
    with pytest.raises(ValueError, match="prior_temperature must be a finite number >= 0, got -1"):
        _model(make_env, pretrained_checkpoint, beta=-1.0, freeze=False)


def test_a_loop_without_the_soft_target_is_warned_about(make_env, pretrained_checkpoint: Path) -> None:
    kwargs = {"policy_kwargs": gpt_policy_kwargs(pretrained_checkpoint, prior_temperature=0.3), **SMALL_DQN}
    with pytest.warns(UserWarning, match="trained by a loop without the soft target"):
        DQN("GPTQPolicy", make_env(3), **kwargs).learn(120)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # DQfD, whose loop has the soft target: no warning
        DQfD("GPTQPolicy", make_env(3), margin_weight=0.0, **kwargs).learn(120)


def test_n_step_returns_are_warned_about(make_env, pretrained_checkpoint: Path) -> None:
    with pytest.warns(UserWarning, match=r"n-step returns \(n = 3\) with prior_temperature.*once every 3 steps"):
        _model(make_env, pretrained_checkpoint, beta=0.3, freeze=True, n_steps=3)


class _CrashOnAction(gym.Wrapper):
    """The toy env where one action always ends the episode as a collision would: terminated, reward -10."""

    CRASH = 2

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if int(action) == self.CRASH:
            return obs, -10.0, True, False, info
        return obs, reward, terminated, truncated, info


def test_the_safety_critic_learns_which_action_crashes_and_the_policy_stops_taking_it(
    make_env, pretrained_checkpoint: Path, random_observations, tmp_path: Path
) -> None:
    """C(s, a) rises toward 1 for the action that always ends in a collision and stays low for the others; acting
    (greedy and sampled) then avoids it where the clone's prior chose it, and a saved model keeps the critic."""
    policy_kwargs = gpt_policy_kwargs(pretrained_checkpoint, prior_temperature=0.3, freeze_backbone=True,
                                      q_init_offset=0.5, cost_threshold=0.3)
    model = DQfD("GPTQPolicy", _CrashOnAction(make_env(3)), policy_kwargs=policy_kwargs, margin_weight=0.0, seed=0,
                 learning_rate=5e-3, **SMALL_DQN)
    obs = torch.from_numpy(random_observations(np.random.default_rng(9), 300, history=3))
    with torch.no_grad():
        scores = model.q_net(obs)
        cost_before = torch.sigmoid(model.q_net.q_log_prior_and_cost(obs)[2])
    prior_crashes = scores.argmax(1) == _CrashOnAction.CRASH
    assert prior_crashes.float().mean() > 0.1  # the clone takes that action often enough for the test to tell
    assert torch.allclose(cost_before, torch.full_like(cost_before, 0.01))  # nothing is restricted at first
    model.learn(1_500)
    assert "train/cost_loss" in model.logger.name_to_value
    with torch.no_grad():
        cost = torch.sigmoid(model.q_net.q_log_prior_and_cost(obs)[2])
    assert cost[:, _CrashOnAction.CRASH].min() > 0.5  # well over the bound of 0.3 in every state
    assert cost[:, :_CrashOnAction.CRASH].max() < 0.1
    greedy, _ = model.predict(obs.numpy(), deterministic=True)
    sampled, _ = model.predict(obs.numpy(), deterministic=False)
    assert not np.any(greedy == _CrashOnAction.CRASH) and not np.any(sampled == _CrashOnAction.CRASH)
    model.save(tmp_path / "m.zip")
    loaded = DQN.load(tmp_path / "m.zip", device="cpu")
    assert loaded.policy.cost_threshold == 0.3 and loaded.q_net.cost_head is not None
    np.testing.assert_array_equal(loaded.predict(obs.numpy(), deterministic=True)[0], greedy)


def test_where_every_action_is_over_the_bound_the_safety_critic_picks_the_least_risky(
    make_env, pretrained_checkpoint: Path
) -> None:
    policy_kwargs = gpt_policy_kwargs(pretrained_checkpoint, prior_temperature=0.3, cost_threshold=0.2)
    q_net = DQfD("GPTQPolicy", make_env(3), policy_kwargs=policy_kwargs, margin_weight=0.0, **SMALL_DQN).q_net
    scores = torch.tensor([[3.0, 2.0, 1.0], [3.0, 2.0, 1.0], [3.0, 2.0, 1.0]])
    probability = torch.tensor([[0.5, 0.1, 0.1], [0.9, 0.6, 0.3], [0.1, 0.1, 0.1]])
    actions = q_net.greedy_actions(scores, torch.logit(probability))
    assert actions.flatten().tolist() == [1, 2, 0]  # best allowed; none allowed: least risky; all allowed: best


def test_bad_safety_critic_settings_are_refused(make_env, pretrained_checkpoint: Path) -> None:
    for kwargs, message in [({"cost_threshold": 0.2}, "needs prior_temperature > 0"),
                            ({"prior_temperature": 0.3, "cost_threshold": 1.0}, "probability in"),
                            ({"prior_temperature": 0.3, "cost_gamma": 1.0}, "cost_gamma must be in"),
                            ({"prior_temperature": 0.3, "cost_lr_scale": 0.0}, "cost_lr_scale must be")]:
        with pytest.raises(ValueError, match=message):
            DQfD("GPTQPolicy", make_env(3), policy_kwargs=gpt_policy_kwargs(pretrained_checkpoint, **kwargs),
                 **SMALL_DQN)
    with pytest.raises(ValueError, match="one-step transitions"):
        DQfD("GPTQPolicy", make_env(3), policy_kwargs=gpt_policy_kwargs(
            pretrained_checkpoint, prior_temperature=0.3, cost_threshold=0.2), n_steps=3, **SMALL_DQN)


def test_a_policy_with_a_safety_critic_is_not_exported_to_onnx(make_env, pretrained_checkpoint: Path,
                                                                tmp_path: Path) -> None:
    """Its actions are the restricted argmax, which a graph of the Q-values alone would not give."""
    from sb3_gpt import export_onnx

    policy_kwargs = gpt_policy_kwargs(pretrained_checkpoint, prior_temperature=0.3, cost_threshold=0.2)
    model = DQfD("GPTQPolicy", make_env(3), policy_kwargs=policy_kwargs, margin_weight=0.0, **SMALL_DQN)
    with pytest.raises(ValueError, match="safety critic"):
        export_onnx(model.policy, tmp_path / "m.onnx")
    assert not (tmp_path / "m.onnx").exists()
