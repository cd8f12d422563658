"""sb3_gpt.dqfd: DQN with DQfD's large-margin demonstration loss."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
import torch
from stable_baselines3 import DQN
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_gpt import DQfD

from .conftest import ToyEntityEnv, _random_observations, expert_action

SMALL_DQN: dict[str, Any] = {"buffer_size": 1_000, "learning_starts": 50, "batch_size": 16, "train_freq": 4}


def _demonstrations(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    obs = _random_observations(np.random.default_rng(seed), n)
    return obs, np.array([expert_action(o) for o in obs])


def test_margin_loss_matches_a_hand_computed_value(make_env) -> None:
    model = DQfD("MlpPolicy", make_env(None), margin=0.8, **SMALL_DQN)
    q = torch.tensor([[1.0, 0.5, 0.0],    # demonstrated 0, best by 0.5 < margin: max(1.0, 1.3, 0.8) - 1.0 = 0.3
                      [2.0, 0.0, 0.1],    # demonstrated 0, best by 1.9 >= margin: 0
                      [1.0, 0.0, 0.2]])   # demonstrated 2: max(1.8, 0.8, 0.2) - 0.2 = 1.6
    model.q_net.forward = lambda obs: q  # the loss only needs Q(s, .)
    loss = model.margin_loss(torch.zeros(3, 4, 5), torch.tensor([0, 0, 2]))
    assert loss.item() == pytest.approx((0.3 + 0.0 + 1.6) / 3)


def test_the_margin_loss_teaches_the_demonstrated_actions(make_env) -> None:
    """With a reward that says nothing about the demonstrator (always 0), only the margin loss can make the greedy
    policy agree with it on held-out states; plain DQN with the same seed stays near chance."""

    class ZeroReward(type(make_env(None))):
        def step(self, action):
            obs, _, terminated, truncated, info = super().step(action)
            return obs, 0.0, terminated, truncated, info

    demos = _demonstrations(2000, seed=1)
    held_out, labels = _demonstrations(500, seed=2)
    kwargs = {**SMALL_DQN, "batch_size": 64, "learning_rate": 1e-3, "seed": 0, "policy_kwargs": {"net_arch": [64]}}
    agreement = {}
    for name, model in {"dqfd": DQfD("MlpPolicy", ZeroReward(), demonstrations=demos, margin_weight=1.0, **kwargs),
                        "dqn": DQN("MlpPolicy", ZeroReward(), **kwargs)}.items():
        model.learn(3000)
        actions, _ = model.predict(held_out, deterministic=True)
        agreement[name] = float(np.mean(actions == labels))
    assert agreement["dqfd"] >= 0.8, agreement
    assert agreement["dqn"] < 0.6, agreement


def test_without_demonstrations_or_double_q_it_trains_exactly_as_dqn(make_env) -> None:
    runs = []
    for cls, kwargs in ((DQN, {}), (DQfD, {"double_q": False})):
        model = cls("MlpPolicy", make_env(None), seed=3, **kwargs, **SMALL_DQN)
        model.learn(300)
        runs.append(model.q_net.state_dict())
    assert all(torch.equal(runs[0][k], runs[1][k]) for k in runs[0])


class DoubleQTarget(torch.nn.Module):
    """Stands for SB3's target network in ``DQN.train``, which takes the max over what it returns: returning only
    ``Q_target(s', argmax_a Q(s', a))`` makes SB3's own loop compute Double DQN's target."""

    def __init__(self, online: torch.nn.Module, target: torch.nn.Module) -> None:
        super().__init__()
        self.online, self.target = online, target

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return self.target(observations).gather(1, self.online(observations).argmax(dim=1, keepdim=True))


def _gradient_steps(model: DQN, steps: int) -> list[float]:
    """``steps`` calls of ``model.train`` (one gradient step each) on batches drawn after seeding with 11; their TD
    losses as SB3 logs them."""
    model.set_random_seed(11)  # the replay batches: SB3's buffer draws them from numpy's global generator
    losses = []
    for _ in range(steps):
        model.train(gradient_steps=1, batch_size=SMALL_DQN["batch_size"])
        losses.append(model.logger.name_to_value["train/loss"])
    return losses


class EndingToyEnv(ToyEntityEnv):
    """The toy env with episodes that terminate (so the TD target's ``dones`` matter), some after 5 steps."""

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, reward, _, truncated, info = super().step(action)
        return obs, reward, truncated or bool(obs[0, 1] > 0.8), False, info


@pytest.mark.parametrize("double_q", [False, True])
def test_with_margin_weight_0_it_gives_the_losses_and_parameters_of_sb3s_train(double_q) -> None:
    """DQfD.train copies SB3's DQN.train loop (sb3_gpt/dqfd.py says why): with margin weight 0 it must give SB3's
    losses and parameters step for step; with double_q, those of SB3's loop with a Double DQN target. A change in
    SB3's loop that the copy misses fails here, at the SB3 version installed. n-step returns, terminations and a
    gradient clip that acts on every step make every part of the loop count."""
    settings = {**SMALL_DQN, "n_steps": 3, "max_grad_norm": 0.05, "seed": 3}
    models = {}
    for name, cls, kwargs in (("sb3", DQN, {}), ("dqfd", DQfD, {"double_q": double_q, "margin_weight": 0.0,
                                                                "demonstrations": _demonstrations(50, 0)})):
        models[name] = cls("MlpPolicy", EndingToyEnv(), **kwargs, **settings)
        models[name].learn(48)  # the same replay buffer (as many steps as fit before learning_starts = 50)
        assert models[name]._n_updates == 0
    assert models["sb3"].replay_buffer.dones[:48].any()
    if double_q:
        models["sb3"].q_net_target = DoubleQTarget(models["sb3"].q_net, models["sb3"].q_net_target)
    initial = {k: v.clone() for k, v in models["sb3"].policy.state_dict().items()}
    losses = {name: _gradient_steps(model, 20) for name, model in models.items()}
    assert losses["dqfd"] == losses["sb3"] and len(set(losses["sb3"])) > 1
    sb3, dqfd = (models[name].policy.state_dict() for name in ("sb3", "dqfd"))
    assert sb3.keys() == dqfd.keys() and all(torch.equal(sb3[k], dqfd[k]) for k in sb3)
    assert not all(torch.equal(initial[k], sb3[k]) for k in sb3)  # the 20 steps moved the parameters


def test_the_demonstration_batches_draw_nothing_from_numpys_global_generator(make_env) -> None:
    """SB3's replay buffer draws its batches from numpy's global generator; DQfD draws the demonstration batches
    from its own, so training with the margin loss leaves the global generator where plain DQN leaves it."""
    states = {}
    for name, cls, kwargs in (("dqn", DQN, {}), ("dqfd", DQfD, {"demonstrations": _demonstrations(50, 0)})):
        model = cls("MlpPolicy", make_env(None), seed=3, **kwargs, **SMALL_DQN)
        model.learn(48)
        model.set_random_seed(11)
        model.train(gradient_steps=5, batch_size=16)
        states[name] = np.random.get_state()
    assert states["dqfd"][0] == states["dqn"][0] and np.array_equal(states["dqfd"][1], states["dqn"][1])
    assert states["dqfd"][2:] == states["dqn"][2:]


def test_a_seed_fixes_the_demonstration_batches(make_env) -> None:
    runs = []
    for _ in range(2):
        model = DQfD("MlpPolicy", make_env(None), demonstrations=_demonstrations(50, 0), seed=5, **SMALL_DQN)
        model.learn(200)
        runs.append(model.q_net.state_dict())
    assert all(torch.equal(runs[0][k], runs[1][k]) for k in runs[0])
    model.set_random_seed(7)  # as a resumed run reseeds (intersection_gym.reproduce.training)
    first = model._demo_rng.integers(0, 50, 8)
    model.set_random_seed(7)
    assert np.array_equal(model._demo_rng.integers(0, 50, 8), first)


def test_demonstrations_are_not_saved_and_the_settings_are(make_env, tmp_path) -> None:
    model = DQfD("MlpPolicy", make_env(None), demonstrations=_demonstrations(50, 0), margin=0.5, margin_weight=2.0,
                 **SMALL_DQN)
    model.save(tmp_path / "model.zip")
    loaded = DQfD.load(tmp_path / "model.zip", env=make_env(None))
    assert (loaded.margin, loaded.margin_weight) == (0.5, 2.0)
    assert loaded._demo_obs is None  # trains as DQN until set_demonstrations
    assert isinstance(loaded._demo_rng, np.random.Generator)
    loaded.set_demonstrations(*_demonstrations(10, 1))
    assert loaded._demo_actions.shape == (10,)


def test_demonstrations_are_normalised_like_replay_batches(make_env) -> None:
    """With VecNormalize the replay batches are normalised observations; the demonstrations (given raw, as the
    env returns them) must be normalised with the same current statistics before the margin loss sees them."""
    env = VecNormalize(DummyVecEnv([lambda: make_env(None)]), norm_reward=False)
    demos = _demonstrations(1, seed=0)  # one pair: every pick is this observation
    model = DQfD("MlpPolicy", env, demonstrations=demos, **SMALL_DQN)
    model.learn(100)  # fills the replay buffer and moves the running statistics
    seen: list[torch.Tensor] = []
    normalize = model._normalize_demo_obs
    model._normalize_demo_obs = lambda obs: seen.append(normalize(obs)) or seen[-1]
    model.train(gradient_steps=1, batch_size=8)
    expected = env.normalize_obs(demos[0])
    assert not np.allclose(expected, demos[0], atol=0.1)  # the statistics are not the identity
    assert len(seen) == 1 and seen[0].shape == (8, 4, 5) and seen[0].dtype == torch.float32
    torch.testing.assert_close(seen[0], torch.from_numpy(expected).expand(8, 4, 5))


@pytest.mark.parametrize(("obs_shape", "actions", "message"), [
    ((10, 3, 5), np.zeros(10, np.int64), r"shape \(10, 3, 5\); expected \(M, \*\(4, 5\)\)"),
    ((10, 4, 5), np.zeros(9, np.int64), r"must be \(10,\) integers"),
    ((10, 4, 5), np.zeros(10), r"must be \(10,\) integers"),
    ((10, 4, 5), np.full(10, 3), r"in \[3, 3\]; expected 0..2"),
    ((0, 4, 5), np.zeros(0, np.int64), "no demonstrations"),
])
def test_bad_demonstrations_are_refused_with_what_was_expected(make_env, obs_shape, actions, message) -> None:
    model = DQfD("MlpPolicy", make_env(None), **SMALL_DQN)
    with pytest.raises(ValueError, match=message):
        model.set_demonstrations(np.zeros(obs_shape, np.float32), actions)


class PenaltyToyEnv(ToyEntityEnv):
    """The toy env whose reward is ``-penalty`` for an action other than the expert's (and 0 for the expert's)."""

    def __init__(self, penalty: float) -> None:
        super().__init__()
        self.penalty = penalty

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, -self.penalty * (1.0 - reward), terminated, truncated, info


@pytest.mark.parametrize(("delta", "same"), [(1.0, True), (10.0, False), (math.inf, False)])
def test_past_huber_delta_a_larger_penalty_trains_the_same(delta, same) -> None:
    """With SB3's Huber loss (delta 1) a penalty of 10 and one of 100 move the parameters identically while the
    Q-values are far from both (every such TD error pulls with the same force): the penalty's size is lost. A
    delta at the penalty's scale (or the squared error) keeps it."""
    params = []
    for penalty in (10.0, 100.0):
        model = DQfD("MlpPolicy", PenaltyToyEnv(penalty), margin_weight=0.0, huber_delta=delta, seed=3,
                     **SMALL_DQN)
        model.learn(48)
        assert model.replay_buffer.rewards[:48].min() == -penalty
        _gradient_steps(model, 10)
        params.append(model.policy.state_dict())
    identical = all(torch.equal(params[0][k], params[1][k]) for k in params[0])
    assert identical == same


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"margin": 0.0}, "margin must be > 0, got 0.0"),
    ({"huber_delta": 0.0}, r"huber_delta must be > 0 \(math.inf: the squared error\), got 0.0"),
    ({"huber_delta": math.nan}, "huber_delta must be > 0 .*got nan"),
    ({"margin_weight": -1.0}, "margin_weight must be >= 0, got -1.0"),
    ({"demo_batch_size": 0}, "demo_batch_size must be >= 1, got 0"),
])
def test_bad_settings_are_refused(make_env, kwargs, message) -> None:
    with pytest.raises(ValueError, match=message):
        DQfD("MlpPolicy", make_env(None), **kwargs, **SMALL_DQN)
