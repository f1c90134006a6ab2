"""MergeVectorEnv (the batch engine) behaves as Gymnasium's own SyncVectorEnv over MergeEnv
(the scalar engine, one env at a time): the same observations, rewards, flags and infos for
the same seed and actions, in every autoreset mode, over many episode ends."""

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import coopmerge

N = 6
STEPS = 400  # each env ends about 10 episodes (random actions end one in ~40 steps)


def assert_same(a, b, path="infos"):
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{path}: keys {sorted(a)} vs {sorted(b)}"
        for k in a:
            assert_same(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, np.ndarray) and a.dtype == object:
        assert b.dtype == object and a.shape == b.shape, path
        for i, (x, y) in enumerate(zip(a, b)):
            if x is None:
                assert y is None, f"{path}[{i}]"
            else:
                assert np.array_equal(x, y), f"{path}[{i}]"
    else:
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape and a.dtype == b.dtype, f"{path}: {a.dtype}{a.shape} vs {b.dtype}{b.shape}"
        assert np.array_equal(a, b), f"{path}: {a} vs {b}"


@pytest.mark.parametrize("mode", list(AutoresetMode), ids=lambda m: m.value)
@pytest.mark.parametrize("kwargs", [{}, {"belief": "probability"}], ids=["plain", "belief"])
def test_vector_env_matches_sync_vector_env(mode, kwargs):
    ours = coopmerge.MergeVectorEnv(N, autoreset_mode=mode, threads=2, **kwargs)
    theirs = SyncVectorEnv([lambda: coopmerge.MergeEnv(**kwargs) for _ in range(N)], autoreset_mode=mode)
    assert ours.metadata["autoreset_mode"] == theirs.metadata["autoreset_mode"] == mode
    assert ours.single_observation_space == theirs.single_observation_space
    assert ours.single_action_space == theirs.single_action_space
    o1, i1 = ours.reset(seed=42)
    o2, i2 = theirs.reset(seed=42)
    assert_same(o1, o2, "reset obs")
    assert_same(i1, i2, "reset infos")
    rng = np.random.default_rng(1)
    ends = 0
    for t in range(STEPS):
        actions = rng.integers(0, 7, size=N)
        r1 = ours.step(actions)
        r2 = theirs.step(actions)
        for name, a, b in zip(("obs", "rewards", "terminations", "truncations"), r1[:4], r2[:4]):
            # SyncVectorEnv gives float64 rewards, as ours; the arrays must match exactly
            assert np.array_equal(a, b), f"step {t} {name}: {a} vs {b}"
        assert r1[1].dtype == r2[1].dtype == np.float64
        assert_same(r1[4], r2[4], f"step {t} infos")
        done = r1[2] | r1[3]
        ends += int(done.sum())
        if mode is AutoresetMode.DISABLED and done.any():
            o1, i1 = ours.reset(options={"reset_mask": done})
            o2, i2 = theirs.reset(options={"reset_mask": done})
            assert_same(o1, o2, f"step {t} masked reset obs")
            assert_same(i1, i2, f"step {t} masked reset infos")
    assert ends >= 3 * N, f"only {ends} episode ends: the test did not exercise autoreset"


def test_int_seed_seeds_env_i_as_the_single_env_seeded_s_plus_i():
    envs = coopmerge.MergeVectorEnv(4)
    obs, _ = envs.reset(seed=100)
    for i in range(4):
        single, _ = coopmerge.MergeEnv().reset(seed=100 + i)
        assert np.array_equal(obs[i], single)
    listed, _ = envs.reset(seed=[103, 102, 101, 100])
    assert np.array_equal(listed, obs[::-1])


def test_the_same_seed_gives_the_same_bits_whatever_the_threads_and_engine():
    runs = []
    for threads, engine in [(1, "batch"), (2, "batch"), (1, "scalar")]:
        envs = coopmerge.MergeVectorEnv(37, threads=threads, engine=engine, belief="probability")
        obs, _ = envs.reset(seed=9)
        rng = np.random.default_rng(3)
        trace = [obs]
        for _ in range(150):
            obs, rew, term, trunc, _ = envs.step(rng.integers(0, 7, size=37))
            trace += [obs, rew, term, trunc]
        runs.append(trace)
    for other in runs[1:]:
        for a, b in zip(runs[0], other):
            assert np.array_equal(a, b)


def test_unseeded_reset_continues_each_envs_stream():
    env = coopmerge.MergeEnv()
    first, _ = env.reset(seed=5)
    second, _ = env.reset()
    again = coopmerge.MergeEnv()
    assert np.array_equal(again.reset(seed=5)[0], first)
    assert np.array_equal(again.reset()[0], second)
    assert not np.array_equal(first, second)
