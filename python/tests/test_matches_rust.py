"""The Python envs give the trajectories of the Rust engines for the same seed: the single env
seeded s is `coopmerge rollout --episode-seed s` (env 0 of the Rust VecEnv reset with s), and
with `seeding="vecenv"` env i of the vector env is env i of that VecEnv."""

import json

import numpy as np
import pytest

import coopmerge
from conftest import run_cli

ACTIONS = [6, 6, 5, 4, 3, 3, 2, 6, 6, 6, 5, 5, 4, 3, 1, 0, 3, 3, 6, 6, 6, 6, 5, 5, 5, 4, 4, 3, 3, 3] * 4


def rollout(seed: int, env: int, *flags: str) -> list[dict]:
    # Python's Discrete(7) action k is the spec's (and the CLI's) action k + 1.
    out = run_cli(
        "rollout", "--episode-seed", str(seed), "--env", str(env),
        "--actions", ",".join(str(a + 1) for a in ACTIONS), "--json", *flags,
    )
    return [json.loads(line) for line in out.splitlines()]


def check_trajectory(lines, first_obs, step):
    assert np.array_equal(np.asarray(lines[0]["obs"], dtype=np.float32), first_obs)
    for line, a in zip(lines[1:], ACTIONS):
        assert line["action"] == a + 1
        obs, reward, terminated, truncated, info = step(a)
        assert np.array_equal(np.asarray(line["obs"], dtype=np.float32), obs), line["step"]
        assert reward == pytest.approx(line["reward"], abs=0)
        assert (terminated, truncated) == (line["terminated"], line["truncated"])
        assert (info["collision"], info["goal"]) == (line["collision"], line["goal"])
        if terminated or truncated:
            return
    pytest.fail("the rollout did not end")


@pytest.mark.parametrize("flags,kwargs", [((), {}), (("--belief", "probability"), {"belief": "probability"}), (("--traffic", "mixed"), {"traffic": "mixed"})], ids=["plain", "belief", "mixed"])
@pytest.mark.parametrize("seed", [0, 11, 2**40 + 3])
def test_single_env_follows_the_cli_rollout(seed, flags, kwargs):
    lines = rollout(seed, 0, *flags)
    env = coopmerge.MergeEnv(**kwargs)
    obs, _ = env.reset(seed=seed)
    check_trajectory(lines, obs, env.step)


def test_vecenv_seeding_follows_the_rust_vecenv():
    envs = coopmerge.MergeVectorEnv(5, autoreset_mode="disabled")
    obs, _ = envs.reset(seed=77, options={"seeding": "vecenv"})
    for i in [0, 3, 4]:
        lines = rollout(77, i)
        assert np.array_equal(np.asarray(lines[0]["obs"], dtype=np.float32), obs[i])
    # env 3, stepped inside the vector env while the others take the same actions
    lines = rollout(77, 3)
    done = np.zeros(5, dtype=bool)

    def step(a):
        o, r, te, tr, info = envs.step(np.where(done, 3, a))
        done[:] |= te | tr
        return o[3], r[3], bool(te[3]), bool(tr[3]), {k: bool(info[k][3]) for k in ("collision", "goal")}

    # envs that end before env 3 would refuse a step with autoreset disabled: reset them
    def guarded(a):
        if done.any():
            mask = done.copy()
            mask[3] = False
            if mask.any():
                envs.reset(options={"reset_mask": mask})
                done[mask] = False
        return step(a)

    check_trajectory(lines, obs[3], guarded)
    assert coopmerge.env_stream_seed(77, 3) != coopmerge.env_stream_seed(78, 2)
