"""PQN (parallel Q-learning, Gallici et al. 2024) on coopmerge's batch engine, CleanRL-style:
one file that reads top to bottom, PyTorch, the Gymnasium vector API. No replay buffer and no
target network: every env acts epsilon-greedily, each rollout of `num_steps` gets Q(lambda)
targets computed backwards, then `update_epochs` x `num_minibatches` gradient steps.

It follows CleanRL's pqn.py (and coopmerge's own Rust PQN, algos/src/pqn.rs, whose defaults
these are), so the two can be compared on the same task:

    python python/examples/cleanrl_pqn.py            # 3e6 env steps, 256 envs

At that budget (about 4 minutes on the project's 2-core machine) the greedy policy reached the
goal in 99.9 % of 1000 seeded dense-traffic episodes (0.1 % collisions, no time-outs; seed 0,
2026-12-20); at 1e6 steps it had learned only to wait on the ramp (99.9 % time-outs). The
random policy reaches the goal in 0.5 % of them and collides in 62 % (docs/python.md).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
import torch.nn as nn

import coopmerge


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--total-timesteps", type=int, default=3_000_000)
    p.add_argument("--num-envs", type=int, default=256)
    p.add_argument("--num-steps", type=int, default=32, help="rollout length per env")
    p.add_argument("--learning-rate", type=float, default=1e-3)
    p.add_argument("--anneal-lr", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--gamma", type=float, default=0.95)
    p.add_argument("--q-lambda", type=float, default=0.65)
    p.add_argument("--num-minibatches", type=int, default=64)
    p.add_argument("--update-epochs", type=int, default=4)
    p.add_argument("--max-grad-norm", type=float, default=10.0)
    p.add_argument("--start-e", type=float, default=1.0)
    p.add_argument("--end-e", type=float, default=0.01)
    p.add_argument("--exploration-fraction", type=float, default=0.5)
    p.add_argument("--obs", default="plain", choices=["plain", "fo", "belief"])
    p.add_argument("--threads", type=int, default=2, help="env worker threads (results do not depend on it)")
    p.add_argument("--eval-episodes", type=int, default=1000)
    p.add_argument("--eval-seed", type=int, default=2019)
    p.add_argument("--save", default=None, help="write the final summary JSON here")
    return p.parse_args(argv)


class QNetwork(nn.Module):
    """Linear -> LayerNorm -> ReLU per hidden layer, as PQN and coopmerge's lnmlp.rs."""

    def __init__(self, obs_dim: int, n_actions: int):
        super().__init__()
        self.network = nn.Sequential(
            nn.Linear(obs_dim, 64), nn.LayerNorm(64), nn.ReLU(),
            nn.Linear(64, 32), nn.LayerNorm(32), nn.ReLU(),
            nn.Linear(32, n_actions),
        )

    def forward(self, x):
        return self.network(x)


def linear_schedule(start_e: float, end_e: float, duration: float, t: float) -> float:
    slope = (end_e - start_e) / duration
    return max(slope * t + start_e, end_e)


def evaluate(q: QNetwork, obs_mode: str, episodes: int, seed: int) -> dict:
    """Greedy episodes on the dense traffic of the paper's evaluation (one env per episode, in
    a same-step vector env so that every episode is counted once)."""
    n = min(episodes, 500)
    envs = coopmerge.MergeVectorEnv(n, obs=obs_mode, autoreset_mode="same-step")
    obs, _ = envs.reset(seed=seed)
    outcomes = {"collision": 0, "goal": 0, "timeout": 0}
    counted = 0
    active = np.ones(n, dtype=bool)
    started = n
    while counted < episodes:
        with torch.no_grad():
            actions = q(torch.as_tensor(obs)).argmax(dim=1).numpy()
        obs, _, term, trunc, infos = envs.step(actions)
        ended = (term | trunc) & active
        if ended.any():
            fin = infos["final_info"]
            for k in outcomes:
                outcomes[k] += int(fin[k][ended].sum())
            counted += int(ended.sum())
            # envs beyond the episode budget stop counting
            for i in np.flatnonzero(ended):
                if started >= episodes:
                    active[i] = False
                else:
                    started += 1
    return {
        "episodes": counted,
        "collision_pct": 100.0 * outcomes["collision"] / counted,
        "timeout_pct": 100.0 * outcomes["timeout"] / counted,
        "success_pct": 100.0 * outcomes["goal"] / counted,
    }


def main(argv=None) -> dict:
    args = parse_args(argv)
    batch_size = args.num_envs * args.num_steps
    minibatch_size = batch_size // args.num_minibatches
    num_iterations = max(1, args.total_timesteps // batch_size)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    torch.set_num_threads(1)

    envs = coopmerge.MergeVectorEnv(args.num_envs, obs=args.obs, threads=args.threads, autoreset_mode="same-step")
    obs_dim = envs.single_observation_space.shape[0]
    n_actions = envs.single_action_space.n
    q_network = QNetwork(obs_dim, n_actions)
    optimizer = torch.optim.RAdam(q_network.parameters(), lr=args.learning_rate)

    obs_buf = torch.zeros((args.num_steps, args.num_envs, obs_dim))
    actions_buf = torch.zeros((args.num_steps, args.num_envs), dtype=torch.long)
    rewards_buf = torch.zeros((args.num_steps, args.num_envs))
    terminated_buf = torch.zeros((args.num_steps, args.num_envs))
    # Q of the next state for bootstrapping: of the final observation where an episode was
    # truncated (same-step autoreset gives it), the next observation elsewhere.
    next_q_buf = torch.zeros((args.num_steps, args.num_envs))
    ended_buf = torch.zeros((args.num_steps, args.num_envs))

    global_step = 0
    start = time.time()
    next_obs, _ = envs.reset(seed=args.seed)
    next_obs = torch.as_tensor(next_obs)
    for iteration in range(1, num_iterations + 1):
        if args.anneal_lr:
            optimizer.param_groups[0]["lr"] = (1.0 - (iteration - 1.0) / num_iterations) * args.learning_rate

        # ---- rollout: every env acts epsilon-greedily
        for step in range(args.num_steps):
            epsilon = linear_schedule(args.start_e, args.end_e, args.exploration_fraction * args.total_timesteps, global_step)
            obs_buf[step] = next_obs
            with torch.no_grad():
                greedy = q_network(next_obs).argmax(dim=1).numpy()
            explore = rng.random(args.num_envs) < epsilon
            actions = np.where(explore, rng.integers(0, n_actions, args.num_envs), greedy)
            next_obs_np, reward, terminated, truncated, infos = envs.step(actions)
            global_step += args.num_envs
            bootstrap_obs = next_obs_np.copy()
            ended = terminated | truncated
            if ended.any():
                for i in np.flatnonzero(ended):
                    bootstrap_obs[i] = infos["final_obs"][i]
            with torch.no_grad():
                next_q_buf[step] = q_network(torch.as_tensor(bootstrap_obs)).max(dim=1).values
            actions_buf[step] = torch.as_tensor(actions)
            rewards_buf[step] = torch.as_tensor(reward, dtype=torch.float32)
            terminated_buf[step] = torch.as_tensor(terminated, dtype=torch.float32)
            ended_buf[step] = torch.as_tensor(ended, dtype=torch.float32)
            next_obs = torch.as_tensor(next_obs_np)

        # ---- Q(lambda) targets, backwards; an episode end cuts the lambda-return, a
        # termination also cuts the bootstrap
        with torch.no_grad():
            returns = torch.zeros_like(rewards_buf)
            bootstrap = (1.0 - terminated_buf) * next_q_buf
            returns[-1] = rewards_buf[-1] + args.gamma * bootstrap[-1]
            for t in reversed(range(args.num_steps - 1)):
                # the lambda-return of the next step belongs to the same episode unless it ended here
                next_return = (1.0 - ended_buf[t]) * (
                    args.q_lambda * returns[t + 1] + (1.0 - args.q_lambda) * next_q_buf[t]
                ) + ended_buf[t] * next_q_buf[t]
                returns[t] = rewards_buf[t] + args.gamma * (1.0 - terminated_buf[t]) * next_return

        # ---- epochs x minibatches of MSE steps on the rollout
        b_obs = obs_buf.reshape(-1, obs_dim)
        b_actions = actions_buf.reshape(-1)
        b_returns = returns.reshape(-1)
        for _ in range(args.update_epochs):
            perm = torch.randperm(batch_size)
            for s in range(0, batch_size, minibatch_size):
                idx = perm[s : s + minibatch_size]
                q_taken = q_network(b_obs[idx]).gather(1, b_actions[idx].unsqueeze(1)).squeeze(1)
                loss = ((q_taken - b_returns[idx]) ** 2).mean()
                optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(q_network.parameters(), args.max_grad_norm)
                optimizer.step()

        if iteration % max(1, num_iterations // 10) == 0 or iteration == num_iterations:
            sps = int(global_step / (time.time() - start))
            print(f"step {global_step}  loss {loss.item():.4f}  epsilon {epsilon:.3f}  SPS {sps}", flush=True)

    result = evaluate(q_network, args.obs, args.eval_episodes, args.eval_seed)
    result.update(
        total_timesteps=global_step,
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
