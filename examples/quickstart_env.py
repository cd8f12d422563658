"""Run the env with a classical baseline, record a video, and print the episode summaries.

    python examples/quickstart_env.py            # writes videos/ (needs moviepy for RecordVideo)
"""

import gymnasium as gym
from gymnasium.wrappers import RecordVideo

import intersection_gym  # noqa: F401 - registers UnsignalisedIntersection-v0
from intersection_gym.baselines import RuleBasedPolicy


def main() -> None:
    env = gym.make("UnsignalisedIntersection-v0", render_mode="rgb_array", ego_route="left")
    policy = RuleBasedPolicy(env.unwrapped.config)  # sees only the observation
    env = RecordVideo(env, "videos", episode_trigger=lambda episode: episode == 0, disable_logger=True)
    for seed in range(3):
        obs, info = env.reset(seed=seed)
        while True:
            action, _ = policy.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                print(seed, info["episode_summary"])
                break
    env.close()


if __name__ == "__main__":
    main()
