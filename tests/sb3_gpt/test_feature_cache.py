"""sb3_gpt.feature_cache: a frozen backbone's features remembered by observation content, and GPTQPolicy's use of it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from sb3_gpt import DQfD, GPTConfig, gpt_policy_kwargs
from sb3_gpt.feature_cache import FeatureCache
from sb3_gpt.model import GPTBackbone
from tests.sb3_gpt.conftest import N_ACTIONS, N_ENTITIES, N_FEATURES

SMALL_DQN = {"buffer_size": 1_000, "learning_starts": 50, "batch_size": 16, "train_freq": 4}


class Counting:
    """A backbone's last-step features, counting the observations it encodes."""

    def __init__(self, backbone: GPTBackbone) -> None:
        self.backbone, self.encoded = backbone, 0

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        self.encoded += len(obs)
        return self.backbone(obs, last_only=True)[:, 0]


def _backbone(seed: int = 0) -> GPTBackbone:
    torch.manual_seed(seed)
    config = GPTConfig(n_entities=N_ENTITIES, n_features=N_FEATURES, n_actions=N_ACTIONS, context_length=3,
                       d_model=16, n_heads=2)
    return GPTBackbone(config).eval()


def test_cached_features_are_the_backbones_and_only_new_observations_are_encoded(random_observations) -> None:
    backbone = _backbone()
    compute, cache = Counting(backbone), FeatureCache()
    params = list(backbone.parameters())
    obs = torch.from_numpy(random_observations(np.random.default_rng(0), 40, history=3))
    with torch.no_grad():
        expected = backbone(obs, last_only=True)[:, 0]
    first = cache.features(params, obs[:25], compute)  # 25 new
    assert compute.encoded == 25 and len(cache) == 25
    mixed = obs[torch.tensor([30, 3, 3, 24, 39, 0, 30])]  # 2 new (30 twice, encoded once), 4 seen (3 twice)
    got = cache.features(params, mixed, compute)
    assert compute.encoded == 25 + 2 and len(cache) == 27
    assert (cache.hits, cache.misses) == (4, 25 + 3)
    torch.testing.assert_close(first, expected[:25], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(got, expected[[30, 3, 3, 24, 39, 0, 30]], rtol=1e-5, atol=1e-6)
    assert not got.requires_grad
    # observations that differ in one number are different keys
    changed = obs[:1].clone()
    changed[0, -1, 0, 1] += 1e-6
    cache.features(params, changed, compute)
    assert compute.encoded == 28


def test_the_oldest_entries_go_first_when_full(random_observations) -> None:
    backbone = _backbone()
    compute, cache = Counting(backbone), FeatureCache(capacity=10)
    params = list(backbone.parameters())
    obs = torch.from_numpy(random_observations(np.random.default_rng(1), 14, history=3))
    cache.features(params, obs[:10], compute)
    cache.features(params, obs[10:14], compute)  # overwrites 0..3
    assert len(cache) == 10
    encoded = compute.encoded
    cache.features(params, obs[4:14], compute)
    assert compute.encoded == encoded
    cache.features(params, obs[:1], compute)
    assert compute.encoded == encoded + 1


def test_other_weights_empty_the_cache_and_an_equal_copy_shares_it(random_observations) -> None:
    online, target = _backbone(0), _backbone(1)
    target.load_state_dict(online.state_dict())  # SB3's target network: a copy of the online weights
    cache = FeatureCache()
    obs = torch.from_numpy(random_observations(np.random.default_rng(2), 8, history=3))
    compute_online, compute_target = Counting(online), Counting(target)
    cache.features(list(online.parameters()), obs, compute_online)
    cache.features(list(target.parameters()), obs, compute_target)
    assert compute_target.encoded == 0  # the same weights: the online network's entries serve the target
    with torch.no_grad():
        target.ln_f.bias.add_(0.5)  # now the target's weights differ
        expected = target(obs, last_only=True)[:, 0]
    got = cache.features(list(target.parameters()), obs, compute_target)
    assert compute_target.encoded == 8
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6)
    # the same weights written again (a target update) keep the entries
    with torch.no_grad():
        target.ln_f.bias.copy_(target.ln_f.bias.clone())
    cache.features(list(target.parameters()), obs, compute_target)
    assert compute_target.encoded == 8


@pytest.mark.parametrize("capacity", [0, -3, 2.5, True])
def test_a_bad_capacity_is_refused(capacity) -> None:
    with pytest.raises(ValueError, match="capacity"):
        FeatureCache(capacity)


def _prior_model(make_env, checkpoint: Path, **kwargs) -> DQfD:
    policy_kwargs = gpt_policy_kwargs(checkpoint, prior_temperature=0.3, freeze_backbone=True, q_init_offset=0.5,
                                      **kwargs)
    return DQfD("GPTQPolicy", make_env(3), policy_kwargs=policy_kwargs, margin_weight=0.0, seed=0,
                learning_rate=1e-3, **SMALL_DQN)


def test_a_frozen_backbone_trains_the_same_with_the_cache_and_encodes_far_less(make_env,
                                                                               pretrained_checkpoint: Path) -> None:
    """The same seed with and without the cache: the same TD losses up to float rounding, the same greedy
    actions; the cache (shared by the online and target networks) answered most lookups."""
    losses: dict[bool, list[float]] = {}
    models = {}
    for cache in (False, True):
        model = _prior_model(make_env, pretrained_checkpoint, cache_features=cache)
        losses[cache] = recorded = []

        def td_loss(current, target, loss=model._td_loss, recorded=recorded):
            value = loss(current, target)
            recorded.append(value.item())
            return value

        model._td_loss = td_loss
        model.learn(600)
        models[cache] = model
    assert len(losses[True]) == len(losses[False]) > 100
    np.testing.assert_allclose(losses[True], losses[False], rtol=1e-4, atol=1e-6)
    with_cache, without = models[True], models[False]
    cache = with_cache.q_net.features_extractor.feature_cache
    assert cache is not None and cache is with_cache.q_net_target.features_extractor.feature_cache
    assert without.q_net.features_extractor.feature_cache is None
    assert cache.hits > 4 * cache.misses
    for a, b in zip(with_cache.q_net.q_net.parameters(), without.q_net.q_net.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    obs = np.stack([make_env(3).reset(seed=s)[0] for s in range(30)])
    np.testing.assert_array_equal(with_cache.predict(obs, deterministic=True)[0],
                                  without.predict(obs, deterministic=True)[0])


def test_the_cache_is_only_for_a_frozen_backbone_and_survives_save_and_load(make_env, pretrained_checkpoint: Path,
                                                                            tmp_path: Path) -> None:
    trainable = DQfD("GPTQPolicy", make_env(3), policy_kwargs=gpt_policy_kwargs(pretrained_checkpoint),
                     margin_weight=0.0, **SMALL_DQN)
    assert trainable.q_net.features_extractor.feature_cache is None
    model = _prior_model(make_env, pretrained_checkpoint, feature_cache_size=500)
    model.learn(100)
    model.save(tmp_path / "model")
    loaded = DQfD.load(tmp_path / "model", env=make_env(3))
    cache = loaded.q_net.features_extractor.feature_cache
    assert cache is not None and cache.capacity == 500 and len(cache) == 0
    obs = np.stack([make_env(3).reset(seed=s)[0] for s in range(20)])
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    with pytest.raises(ValueError, match="feature_cache_size"):
        _prior_model(make_env, pretrained_checkpoint, feature_cache_size=0)
