"""coopmerge/Merge-v0 passes Gymnasium's and Stable-Baselines3's own env checkers with no
warning, for every observation the paper compares."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import coopmerge

VARIANTS = [
    {},
    {"obs": "fo"},
    {"belief": "probability"},
    {"belief": "grid", "traffic": "mixed"},
]


@pytest.mark.parametrize("kwargs", VARIANTS, ids=lambda k: ",".join(f"{a}={b}" for a, b in k.items()) or "plain")
def test_gymnasium_check_env_passes_without_warnings(kwargs):
    env = gym.make(coopmerge.ENV_ID, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped)
        gym_check_env(gym.make(coopmerge.ENV_ID, render_mode="rgb_array", **kwargs).unwrapped)


@pytest.mark.parametrize("kwargs", VARIANTS, ids=lambda k: ",".join(f"{a}={b}" for a, b in k.items()) or "plain")
def test_sb3_check_env_passes_without_warnings(kwargs):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(coopmerge.MergeEnv(**kwargs), warn=True)


def test_make_applies_gymnasiums_default_wrappers_and_steps():
    env = gym.make(coopmerge.ENV_ID)
    assert env.spec.id == "coopmerge/Merge-v0"
    obs, info = env.reset(seed=0)
    assert obs.shape == (15,) and obs.dtype == np.float32 and info == {}
    obs, reward, terminated, truncated, info = env.step(3)
    assert set(info) == {"collision", "goal", "timeout"}
    assert isinstance(reward, float)


def test_make_vec_builds_the_batch_engine():
    envs = gym.make_vec(coopmerge.ENV_ID, num_envs=8, vectorization_mode="vector_entry_point")
    assert isinstance(envs.unwrapped, coopmerge.MergeVectorEnv)
    obs, _ = envs.reset(seed=1)
    assert obs.shape == (8, 15) and obs.dtype == np.float32
    obs, rewards, terminations, truncations, infos = envs.step(np.full(8, 3))
    assert rewards.shape == (8,) and terminations.dtype == np.bool_


@pytest.mark.parametrize("kwargs", VARIANTS, ids=lambda k: ",".join(f"{a}={b}" for a, b in k.items()) or "plain")
def test_every_observation_lies_in_the_observation_space(kwargs):
    # 20k env steps of random actions, with autoreset: the Box bounds hold every value.
    envs = coopmerge.MergeVectorEnv(64, **kwargs)
    space = envs.single_observation_space
    obs, _ = envs.reset(seed=7)
    rng = np.random.default_rng(0)
    lo, hi = space.low, space.high
    for _ in range(320):
        assert ((obs >= lo) & (obs <= hi)).all(), (obs.min(axis=0), obs.max(axis=0))
        obs, *_ = envs.step(rng.integers(0, 7, size=64))


def test_rgb_array_render_is_the_top_down_frame():
    env = gym.make(coopmerge.ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    # road, cars and background: many colours, not a blank buffer
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 10
    envs = coopmerge.MergeVectorEnv(2, render_mode="rgb_array")
    envs.reset(seed=0)
    frames = envs.render()
    assert len(frames) == 2 and frames[0].shape == frame.shape
    # env 0 of the vector env seeded 0 is the single env seeded 0: the same picture
    assert np.array_equal(frames[0], frame)
