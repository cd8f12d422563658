"""sb3_gpt: a GPT over entity observations, pretrained by behaviour cloning, as a Stable-Baselines3 DQN policy.

Works on any env with ``Box(N, F)`` or ``Box(K, N, F)`` float32 observations (column 0 presence, row 0 the
controlled agent) and ``Discrete(A)`` actions. Importing this package registers ``"GPTQPolicy"`` as a DQN
policy alias, so ``DQN("GPTQPolicy", env)`` works (also for :class:`DQfD`, DQN with a demonstration margin loss).
"""

from stable_baselines3 import DQN

from sb3_gpt.checkpoint import CheckpointError, load_checkpoint, read_checkpoint_config, save_checkpoint
from sb3_gpt.cloned_policy import ClonedPolicy
from sb3_gpt.dqfd import DQfD
from sb3_gpt.feature_cache import FeatureCache
from sb3_gpt.history_buffer import HistoryReplayBuffer, NStepHistoryReplayBuffer, history_replay_kwargs
from sb3_gpt.model import GPT, GPTBackbone, GPTConfig
from sb3_gpt.onnx_export import check_onnx, export_onnx
from sb3_gpt.policy import GPTFeaturesExtractor, GPTQPolicy, gpt_policy_kwargs
from sb3_gpt.pretrain import pretrain

DQN.policy_aliases["GPTQPolicy"] = GPTQPolicy

__all__ = [
    "GPT",
    "CheckpointError",
    "ClonedPolicy",
    "DQfD",
    "FeatureCache",
    "GPTBackbone",
    "GPTConfig",
    "GPTFeaturesExtractor",
    "GPTQPolicy",
    "HistoryReplayBuffer",
    "NStepHistoryReplayBuffer",
    "check_onnx",
    "export_onnx",
    "gpt_policy_kwargs",
    "history_replay_kwargs",
    "load_checkpoint",
    "pretrain",
    "read_checkpoint_config",
    "save_checkpoint",
]
