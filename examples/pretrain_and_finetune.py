"""The DRL-GPT pipeline in a few lines: expert demonstrations -> GPT behaviour cloning -> DQN fine-tuning.

    python examples/pretrain_and_finetune.py --episodes 200 --steps 5000 --out runs/example

For the measured experiment (seeds, ablation, baselines, curves) see ``intersection-gym reproduce --preset paper``.
"""

import argparse
from pathlib import Path

import gymnasium as gym
from stable_baselines3 import DQN

import intersection_gym  # noqa: F401
import sb3_gpt  # noqa: F401 - registers "GPTQPolicy"
from intersection_gym.data.dataset import load_split
from intersection_gym.data.expert import collect
from sb3_gpt import GPTConfig, gpt_policy_kwargs, pretrain, save_checkpoint


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--out", type=Path, default=Path("runs/example"))
    args = parser.parse_args()

    report = collect(args.episodes, args.out / "demos", first_seed=0, overwrite=True)  # SUMO's driver as the expert
    print("expert:", report.rates)

    env = gym.make("UnsignalisedIntersection-v0")
    config = GPTConfig(n_entities=8, n_features=12, n_actions=3, context_length=1, d_model=64)
    model, history = pretrain(load_split(args.out / "demos", "train"), config, epochs=5, batch_size=256, lr=1e-3,
                              val_episodes=load_split(args.out / "demos", "test"))
    print("validation action accuracy:", history[-1]["val_accuracy"])
    checkpoint = save_checkpoint(model, args.out / "gpt", env.observation_space, env.action_space, overwrite=True)

    # the fine-tuning recipe of the paper preset (intersection_gym/presets/paper.toml, chosen on validation seeds)
    agent = DQN("GPTQPolicy", env, learning_rate=3e-4, exploration_initial_eps=0.2, exploration_final_eps=0.05,
                exploration_fraction=0.2, learning_starts=1000, target_update_interval=1000, batch_size=128,
                buffer_size=100_000, n_steps=3,
                policy_kwargs=gpt_policy_kwargs(checkpoint, q_init_scale=0.5, q_init_offset=0.0))
    agent.learn(args.steps)
    agent.save(args.out / "drl_gpt.zip")
    env.close()


if __name__ == "__main__":
    main()
