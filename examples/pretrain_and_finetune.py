"""The DRL-GPT pipeline in a few lines: demonstrations -> GPT behaviour cloning -> DQN fine-tuning.

    python examples/pretrain_and_finetune.py --episodes 200 --steps 5000 --out runs/example

The recipe is the ``paper`` preset's (``intersection_gym/presets/paper.toml``) at a smaller size and without its
DAgger rounds: RBS, the rule-based baseline, demonstrates through the agent's own actions; the GPT is cloned on
70% of its episodes; ``sb3_gpt.DQfD`` (DQN with Double DQN targets and a margin loss on the demonstrations)
fine-tunes it with little exploration. For the measured experiment (DAgger, seeds, ablation, baselines, curves)
see ``intersection-gym reproduce --preset paper``.
"""

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

import intersection_gym  # noqa: F401 - registers the env
from intersection_gym.baselines import RuleBasedPolicy
from intersection_gym.data.dagger import demonstrate
from sb3_gpt import DQfD, GPTConfig, gpt_policy_kwargs, pretrain, save_checkpoint


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--out", type=Path, default=Path("runs/example"))
    args = parser.parse_args()

    env = gym.make("UnsignalisedIntersection-v0")
    config = env.unwrapped.config
    env.close()  # demonstrate() makes its own env: libsumo runs one simulation per process
    episodes, seeds = demonstrate(RuleBasedPolicy(config), config, args.episodes)  # successful ones, TRS seeds
    print("demonstrator outcomes:", seeds["outcomes"])
    cut = int(0.7 * len(episodes))
    train, held_out = episodes[:cut], episodes[cut:]

    gpt_config = GPTConfig(n_entities=8, n_features=12, n_actions=3, context_length=1, d_model=64)
    model, history = pretrain(train, gpt_config, epochs=10, batch_size=256, lr=1e-3, val_episodes=held_out)
    print("held-out action accuracy:", history[-1]["val_accuracy"])
    env = gym.make("UnsignalisedIntersection-v0")
    checkpoint = save_checkpoint(model, args.out / "gpt", env.observation_space, env.action_space, overwrite=True)

    # DQfD's demonstration pairs: every (observation, demonstrated action) of the cloning episodes
    observations = np.concatenate([e.observations[:-1] for e in train])
    actions = np.concatenate([e.actions for e in train])
    agent = DQfD("GPTQPolicy", env, demonstrations=(observations, actions), margin=0.8, margin_weight=1.0,
                 learning_rate=1e-4, exploration_initial_eps=0.05, exploration_final_eps=0.05,
                 learning_starts=1000, target_update_interval=1000, batch_size=128, buffer_size=100_000, n_steps=3,
                 policy_kwargs=gpt_policy_kwargs(checkpoint, q_init_scale=0.5, q_init_offset=0.0))
    agent.learn(args.steps)
    agent.save(args.out / "drl_gpt.zip")
    env.close()


if __name__ == "__main__":
    main()
