"""sb3_gpt.onnx_export: the exported Q-network matches PyTorch at any batch size."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from stable_baselines3 import DQN

from sb3_gpt import check_onnx, export_onnx

pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

TINY = {"buffer_size": 100}


@pytest.mark.parametrize("history", [None, 3])
def test_onnx_matches_torch(make_env, pretrained_checkpoint: Path, random_observations, tmp_path, history) -> None:
    model = DQN("GPTQPolicy", make_env(history), policy_kwargs={"gpt_checkpoint": pretrained_checkpoint}, **TINY)
    modes = (model.q_net.training, model.q_net_target.training)
    path = export_onnx(model.policy, tmp_path / "q.onnx")
    rng = np.random.default_rng(0)
    for batch in (1, 7):  # the batch axis is dynamic
        assert check_onnx(path, model.policy, random_observations(rng, batch, history=history)) <= 1e-4
    assert (model.q_net.training, model.q_net_target.training) == modes  # export and check leave modes alone


def test_check_onnx_detects_a_different_network(make_env, random_observations, tmp_path: Path) -> None:
    exported, other = (DQN("GPTQPolicy", make_env(None), seed=s, **TINY) for s in (0, 1))
    path = export_onnx(exported.policy, tmp_path / "q.onnx")
    with pytest.raises(AssertionError, match="ONNX"):
        check_onnx(path, other.policy, random_observations(np.random.default_rng(0), 4))
