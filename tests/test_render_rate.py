"""Rendered video plays at simulated speed: a frame per step at render_fps = 1 / dt, a new picture every few steps."""

import gymnasium as gym
import numpy as np
import pytest

import pam_gym  # noqa: F401  (registers PAMPosition-v0)
from pam_gym.envs.rendering import DRAW_RATE

pytest.importorskip("pygame")


def record(env, seconds):
    """The frames a recorder captures (after the reset and after every step) over one episode."""
    env.reset(seed=0)
    frames = [env.render()]
    truncated = False
    while not truncated:
        truncated = env.step(np.array([4.0], dtype=np.float32))[3]
        frames.append(env.render())
    return frames


@pytest.mark.parametrize("dt, fps, every", [(1e-3, 1000, 20), (5e-3, 200, 4)])
def test_an_episode_of_n_seconds_gives_n_seconds_of_frames_at_the_metadata_rate(dt, fps, every):
    seconds = 0.4
    env = gym.make("PAMPosition-v0", render_mode="rgb_array", dt=dt, episode_seconds=seconds)
    assert env.metadata["render_fps"] == fps
    frames = record(env, seconds)
    assert (len(frames) - 1) / env.metadata["render_fps"] == pytest.approx(seconds, rel=1e-12)  # steps / rate
    pictures = [frames[0]] + [b for a, b in zip(frames, frames[1:]) if b is not a]  # new drawings
    assert len(pictures) == seconds * DRAW_RATE + 1 == len(frames[::every])
    assert all(not np.array_equal(a, b) for a, b in zip(pictures, pictures[1:]))  # each shows the motion
    assert not frames[0].flags.writeable  # one picture returned for several steps: not to be changed
    env.reset(seed=1)
    assert env.render() is not frames[-1]  # a reset draws at once


def test_gymnasium_record_video_writes_a_video_as_long_as_the_episode(tmp_path):
    pytest.importorskip("moviepy")
    from moviepy import VideoFileClip

    seconds = 0.1
    env = gym.wrappers.RecordVideo(gym.make("PAMPosition-v0", render_mode="rgb_array", episode_seconds=seconds),
                                   str(tmp_path / "video"), episode_trigger=lambda episode: True)
    record(env, seconds)
    assert env.frames_per_sec == 1000 and len(env.recorded_frames) == 101
    env.close()  # writes the video
    (video,) = (tmp_path / "video").glob("*.mp4")
    with VideoFileClip(str(video)) as clip:
        assert clip.duration == pytest.approx(seconds, abs=2e-3)
