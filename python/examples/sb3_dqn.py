"""Stable-Baselines3's DQN on coopmerge's batch engine through the SB3 VecEnv adapter: SB3
steps `--num-envs` merge scenarios per call into Rust, with no DummyVecEnv of Python envs.

    python python/examples/sb3_dqn.py --total-timesteps 1000000

The greedy policy is then evaluated on 1000 seeded dense-traffic episodes and compared with the
random policy, which reaches the goal in 0.5 % of such episodes. At the default budget (1e6
steps, about 10 minutes on the project's 2-core machine) it reached the goal in 99.1 % (0.4 %
collisions, 0.5 % time-outs; seed 0, 2026-12-20); at 3e5 steps with a gradient step per 16
transitions it had only learned to wait on the ramp (docs/python.md).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from stable_baselines3 import DQN
from stable_baselines3.common.vec_env import VecMonitor

import coopmerge
from coopmerge.sb3 import MergeSB3VecEnv


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--total-timesteps", type=int, default=1_000_000)
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--obs", default="plain", choices=["plain", "fo", "belief"])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--learning-starts", type=int, default=5_000)
    p.add_argument("--eval-episodes", type=int, default=1000)
    p.add_argument("--eval-seed", type=int, default=2019)
    p.add_argument("--save", default=None, help="write the final summary JSON here")
    return p.parse_args(argv)


def evaluate(model: DQN, obs_mode: str, episodes: int, seed: int) -> dict:
    """Greedy episodes 0..episodes, each env of a same-step batch counting one at a time."""
    n = min(episodes, 250)
    envs = MergeSB3VecEnv(n, obs=obs_mode)
    envs.seed(seed)
    obs = envs.reset()
    counts = {"collision": 0, "goal": 0, "timeout": 0}
    done_eps, started = 0, n
    active = np.ones(n, dtype=bool)
    while done_eps < episodes:
        actions, _ = model.predict(obs, deterministic=True)
        obs, _, dones, infos = envs.step(actions)
        for i in np.flatnonzero(dones & active):
            for k in counts:
                counts[k] += int(infos[i][k])
            done_eps += 1
            if started >= episodes:
                active[i] = False
            else:
                started += 1
    return {f"{k}_pct" if k != "goal" else "success_pct": 100.0 * v / done_eps for k, v in counts.items()} | {
        "episodes": done_eps
    }


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(1)
    envs = VecMonitor(MergeSB3VecEnv(args.num_envs, obs=args.obs, threads=args.threads))
    model = DQN(
        "MlpPolicy",
        envs,
        # the reference's DQN (configs/paper.toml [dqn]) where SB3 has the setting: 400k
        # transitions, batch 32, gamma 0.95, a gradient step per 4 transitions, the target
        # every 5000 steps, epsilon 1 -> 0.01 over half the budget; a larger learning rate
        # for the shorter budget, and no prioritized replay (SB3 has none)
        learning_rate=5e-4,
        buffer_size=400_000,
        learning_starts=args.learning_starts,
        batch_size=32,
        gamma=0.95,
        train_freq=1,  # per vector step of num_envs transitions ...
        gradient_steps=max(1, args.num_envs // 4),  # ... one gradient step per 4 of them
        target_update_interval=5_000,
        exploration_fraction=0.5,
        exploration_final_eps=0.01,
        policy_kwargs={"net_arch": [64, 32]},
        seed=args.seed,
        device="cpu",
    )
    start = time.time()
    model.learn(total_timesteps=args.total_timesteps, progress_bar=False)
    result = evaluate(model, args.obs, args.eval_episodes, args.eval_seed)
    result.update(
        total_timesteps=model.num_timesteps,
        train_seconds=round(time.time() - start, 1),
        random_policy_success_pct=coopmerge.evaluate("random", episodes=args.eval_episodes, seed=args.eval_seed)["success_pct"],
    )
    print(json.dumps(result))
    if args.save:
        with open(args.save, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()
