"""Env-step throughput from Python, side by side in one run: coopmerge's batch engine through
`MergeVectorEnv`, the same engine measured from Rust (`coopmerge bench env`), one coopmerge env
through `gymnasium.make`, EnvPool's native Merge-v0 and highway-env's merge-v0.

Random actions and autoreset everywhere. The contestants run in alternating rounds (each for
about `--seconds`), so that a slow minute of a shared machine slows every contestant of that
round alike; the report gives each one's best and median rate and, per round, the ratio of the
Python rate to the Rust rate measured just before it.

    python python/benchmarks/bench_envs.py --out docs/figures/python_envs   # JSON + PNG + SVG

Contestants whose package is missing (envpool, highway-env) are reported as skipped.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]


def rust_rate(binary: str, envs: int, threads: int, seconds: float) -> float:
    """`coopmerge bench env` on the batch engine: env steps per second measured in Rust."""
    # about `seconds` of stepping at ~5 M env-steps/s per thread
    steps = max(50, int(seconds * 5e6 * threads / envs))
    out = subprocess.run(
        [binary, "bench", "env", "--engine", "batch", "--envs", str(envs), "--steps", str(steps),
         "--threads", str(threads), "--traffic", "dense", "--json"],
        check=True, capture_output=True, text=True,
    )
    return json.loads(out.stdout)["env_steps_per_s"]


def timed(step, reset, n_envs: int, seconds: float) -> float:
    """Env steps per second of `step()` over about `seconds` (after a warm-up)."""
    reset()
    for _ in range(5):
        step()
    calls, t0 = 0, time.perf_counter()
    while True:
        for _ in range(20):
            step()
        calls += 20
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return calls * n_envs / dt


def coopmerge_vector(envs: int, threads: int, seconds: float) -> float:
    import coopmerge

    env = coopmerge.MergeVectorEnv(envs, threads=threads)
    bank = [np.random.default_rng(k).integers(0, 7, size=envs) for k in range(64)]
    k = [0]

    def step():
        env.step(bank[k[0] & 63])
        k[0] += 1

    return timed(step, lambda: env.reset(seed=0), envs, seconds)


def coopmerge_single(seconds: float) -> float:
    import gymnasium as gym

    import coopmerge  # noqa: F401  (registers the id)

    env = gym.make("coopmerge/Merge-v0")  # with Gymnasium's default wrappers
    rng = np.random.default_rng(0)
    bank = rng.integers(0, 7, size=4096).tolist()
    k = [0]

    def step():
        _, _, te, tr, _ = env.step(bank[k[0] & 4095])
        k[0] += 1
        if te or tr:
            env.reset()

    return timed(step, lambda: env.reset(seed=0), 1, seconds)


def envpool_merge(envs: int, threads: int, seconds: float) -> float:
    import envpool

    env = envpool.make("Merge-v0", env_type="gymnasium", num_envs=envs, num_threads=threads, seed=0)
    n_actions = env.action_space.n
    bank = [np.random.default_rng(k).integers(0, n_actions, size=envs) for k in range(64)]
    k = [0]

    def step():
        env.step(bank[k[0] & 63])
        k[0] += 1

    return timed(step, env.reset, envs, seconds)


def highway_merge(seconds: float) -> float:
    import gymnasium as gym
    import highway_env  # noqa: F401

    env = gym.make("merge-v0")
    rng = np.random.default_rng(0)

    def step():
        _, _, te, tr, _ = env.step(int(rng.integers(0, env.action_space.n)))
        if te or tr:
            env.reset()

    return timed(step, lambda: env.reset(seed=0), 1, seconds)


def available(module: str) -> bool:
    try:
        __import__(module)
        return True
    except Exception:  # noqa: BLE001 (any import failure means: skip it)
        return False


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", type=int, default=4096)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--seconds", type=float, default=2.0, help="per contestant per round")
    p.add_argument("--envpool-envs", type=int, default=8, help="EnvPool's batch (its Merge-v0 is a full highway sim)")
    p.add_argument("--binary", default=os.environ.get("COOPMERGE_BIN", str(REPO / "target/release/coopmerge")))
    p.add_argument("--out", default=None, help="path stem: writes STEM.json, STEM.png, STEM.svg")
    p.add_argument("--plot-only", action="store_true", help="redraw STEM.png/.svg from STEM.json")
    args = p.parse_args(argv)
    if args.plot_only:
        stem = Path(args.out)
        result = json.loads(stem.with_suffix(".json").read_text())
        plot(result, stem)
        return result

    contestants = {
        f"coopmerge Rust (bench env, {args.envs} envs, {args.threads} threads)": lambda: rust_rate(args.binary, args.envs, args.threads, args.seconds),
        f"coopmerge Python MergeVectorEnv ({args.envs} envs, {args.threads} threads)": lambda: coopmerge_vector(args.envs, args.threads, args.seconds),
        "coopmerge Python gymnasium.make (1 env)": lambda: coopmerge_single(args.seconds),
    }
    skipped = []
    if available("envpool"):
        contestants[f"EnvPool Merge-v0 ({args.envpool_envs} envs, {args.threads} threads)"] = lambda: envpool_merge(args.envpool_envs, args.threads, args.seconds)
    else:
        skipped.append("envpool (not installed)")
    if available("highway_env"):
        contestants["highway-env merge-v0 (1 env)"] = lambda: highway_merge(min(args.seconds, 3.0))
    else:
        skipped.append("highway-env (not installed)")

    rates: dict[str, list[float]] = {name: [] for name in contestants}
    ratios = []
    names = list(contestants)
    for r in range(args.rounds):
        for name in names:
            rates[name].append(contestants[name]())
        ratios.append(rates[names[1]][-1] / rates[names[0]][-1])
        print(f"round {r + 1}: " + "  ".join(f"{n.split(' (')[0]} {v[-1]:,.0f}/s" for n, v in rates.items()), flush=True)

    result = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
        "python": sys.version.split()[0],
        "command": " ".join([os.path.basename(sys.executable)] + sys.argv),
        "rounds": args.rounds,
        "seconds_per_contestant": args.seconds,
        "env_steps_per_s": {n: {"best": max(v), "median": statistics.median(v), "rounds": v} for n, v in rates.items()},
        "python_over_rust": {"best": max(ratios), "median": statistics.median(ratios), "rounds": ratios},
        "skipped": skipped,
    }
    print(json.dumps({k: result[k] for k in ("python_over_rust", "skipped")}, indent=1))
    if args.out:
        stem = Path(args.out)
        stem.parent.mkdir(parents=True, exist_ok=True)
        tmp = stem.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(result, indent=1))
        os.replace(tmp, stem.with_suffix(".json"))
        plot(result, stem)
    return result


def plot(result: dict, stem: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result["env_steps_per_s"])
    best = [result["env_steps_per_s"][n]["best"] for n in names]
    med = [result["env_steps_per_s"][n]["median"] for n in names]
    fig, ax = plt.subplots(figsize=(9, 0.6 * len(names) + 1.6))
    y = np.arange(len(names))
    ax.barh(y, med, color="#4c72b0", label="median of rounds")
    ax.scatter(best, y, color="black", marker="|", s=200, label="best round", zorder=3)
    for yi, v, b in zip(y, med, best):
        ax.text(max(v, b) * 1.25, yi, f"{v:,.0f}", va="center", fontsize=8)
    ax.set_xscale("log")
    ax.set_xlim(right=max(best) * 12)
    ax.set_yticks(y, [n.replace(" (", "\n(") for n in names], fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("env steps per second (log scale), random actions, autoreset")
    ax.set_title(f"Env throughput from Python, {result['rounds']} alternating rounds ({result['date']})", fontsize=9)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    for ext in ("png", "svg"):
        fig.savefig(stem.with_suffix(f".{ext}"), dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
