import gymnasium as gym
import numpy as np
import pytest

from intersection_gym.rendering import EGO_CAR


def test_rgb_array_frames_show_the_ego():
    env = gym.make("UnsignalisedIntersection-v0", render_mode="rgb_array")
    try:
        env.reset(seed=0)
        for _ in range(12):
            env.step(1)
        frame = env.render()
    finally:
        env.close()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    assert (frame.reshape(-1, 3) == EGO_CAR).all(axis=1).sum() > 5


def test_record_video_writes_a_file(tmp_path):
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(gym.make("UnsignalisedIntersection-v0", render_mode="rgb_array"), str(tmp_path),
                      episode_trigger=lambda episode: True, disable_logger=True)
    try:
        env.reset(seed=0)
        while True:
            *_, terminated, truncated, _ = env.step(1)
            if terminated or truncated:
                break
    finally:
        env.close()
    assert list(tmp_path.glob("*.mp4"))
