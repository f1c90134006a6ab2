"""The Stable-Baselines3 adapter: the batch engine behaves as SB3's own DummyVecEnv over
MergeEnv, and SB3's DQN trains on it."""

import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3")
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor  # noqa: E402

import coopmerge  # noqa: E402
from coopmerge.sb3 import MergeSB3VecEnv  # noqa: E402

N = 5


def test_adapter_matches_dummy_vec_env():
    ours = MergeSB3VecEnv(N, belief="probability", threads=2)
    theirs = DummyVecEnv([lambda: coopmerge.MergeEnv(belief="probability") for _ in range(N)])
    ours.seed(123)
    theirs.seed(123)
    assert np.array_equal(ours.reset(), theirs.reset())
    rng = np.random.default_rng(0)
    ends = 0
    for t in range(300):
        actions = rng.integers(0, 7, size=N)
        o1, r1, d1, i1 = ours.step(actions)
        o2, r2, d2, i2 = theirs.step(actions)
        assert np.array_equal(o1, o2) and np.array_equal(r1, r2) and np.array_equal(d1, d2), t
        assert r1.dtype == r2.dtype == np.float32
        for a, b in zip(i1, i2):
            assert ("terminal_observation" in a) == ("terminal_observation" in b)
            if "terminal_observation" in a:
                ends += 1
                assert np.array_equal(a["terminal_observation"], b["terminal_observation"])
                assert a["TimeLimit.truncated"] == b["TimeLimit.truncated"]
                for k in ("collision", "goal", "timeout"):
                    assert a[k] == b[k]
    assert ends >= 2 * N


def test_sb3_dqn_trains_on_the_batch_engine():
    envs = VecMonitor(MergeSB3VecEnv(16, threads=2))
    model = sb3.DQN("MlpPolicy", envs, learning_starts=200, buffer_size=5_000, train_freq=4, seed=0, device="cpu")
    model.learn(total_timesteps=2_000)
    assert model.num_timesteps >= 2_000
    obs = envs.reset()
    actions, _ = model.predict(obs, deterministic=True)
    assert actions.shape == (16,)
