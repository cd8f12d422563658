"""Export a DQN policy's Q-network (observation -> Q-values) to ONNX, and check it against PyTorch.

Needs the optional ``onnx`` and ``onnxruntime`` packages (imported only when these functions run). The export
uses PyTorch's TorchScript-based exporter (``dynamo=False``): the newer ``torch.export`` one needs the extra
``onnxscript`` package.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3.dqn.policies import DQNPolicy
from torch import nn

INPUT_NAME = "observation"
OUTPUT_NAME = "q_values"


class _QValues(nn.Module):
    """``obs -> q_net(obs)``: the online Q-network alone (SB3's preprocessing is a float cast for a Box)."""

    def __init__(self, policy: DQNPolicy) -> None:
        super().__init__()
        self.q_net = policy.q_net

    def forward(self, obs: th.Tensor) -> th.Tensor:
        return self.q_net(obs)


def export_onnx(policy: DQNPolicy, path: str | os.PathLike[str], *, opset_version: int = 17) -> Path:
    """Write the online Q-network as an ONNX graph with a dynamic batch axis.

    The graph has one input ``"observation"`` of shape ``(batch, *observation_space.shape)`` float32 and one
    output ``"q_values"`` of shape ``(batch, A)``. The greedy action is ``argmax`` over the last axis.

    :param policy: a DQN policy (e.g. ``model.policy`` of a ``DQN("GPTQPolicy", ...)``)
    :param path: the ``.onnx`` file to write
    :param opset_version: ONNX opset (``scaled_dot_product_attention`` needs 14 or later)
    :return: the path written
    :raises ValueError: for a policy with a safety critic (``cost_threshold``): the graph would not give its actions
    """
    if getattr(policy.q_net, "cost_head", None) is not None:
        raise ValueError("this policy acts through a safety critic (cost_threshold), which restricts the argmax of "
                         "its Q-values; the ONNX graph would hold the Q-values alone and act otherwise: not exported")
    path = Path(path)
    module = _QValues(policy)
    dummy = th.zeros((2, *policy.observation_space.shape), dtype=th.float32, device=policy.device)
    with _eval_mode(module), warnings.catch_warnings(), th.no_grad():
        warnings.filterwarnings("ignore", category=DeprecationWarning)  # the TorchScript exporter announces itself
        warnings.filterwarnings("ignore", category=th.jit.TracerWarning)  # shape checks on the fixed (K, N, F) axes
        th.onnx.export(
            module,
            (dummy,),
            str(path),
            input_names=[INPUT_NAME],
            output_names=[OUTPUT_NAME],
            dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}},
            opset_version=opset_version,
            dynamo=False,
        )
    import onnx

    onnx.checker.check_model(onnx.load(str(path)))
    return path


def check_onnx(
    path: str | os.PathLike[str], policy: DQNPolicy, observations: np.ndarray, *, atol: float = 1e-4
) -> float:
    """Compare the ONNX graph's Q-values (onnxruntime, CPU) with the policy's on a batch of observations.

    :param path: a file written by :func:`export_onnx`
    :param policy: the policy it was exported from
    :param observations: ``(B, *observation_space.shape)``
    :param atol: allowed absolute difference
    :return: the largest absolute difference
    :raises AssertionError: if any Q-value differs by more than ``atol``
    """
    import onnxruntime

    obs = np.asarray(observations, dtype=np.float32)
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    (onnx_q,) = session.run([OUTPUT_NAME], {INPUT_NAME: obs})
    with _eval_mode(policy.q_net), th.no_grad():
        torch_q = policy.q_net(th.as_tensor(obs, device=policy.device)).cpu().numpy()
    np.testing.assert_allclose(onnx_q, torch_q, rtol=0.0, atol=atol, err_msg=f"ONNX {path} vs PyTorch Q-values")
    return float(np.max(np.abs(onnx_q - torch_q)))


@contextmanager
def _eval_mode(module: nn.Module) -> Iterator[None]:
    """Run a block with ``module`` in eval mode, then restore each submodule's previous mode."""
    modes = [(m, m.training) for m in module.modules()]
    module.eval()
    try:
        yield
    finally:
        for m, training in modes:
            m.training = training
