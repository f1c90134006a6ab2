"""What Ray adds per run: the scheduling overhead of `coopmerge.sweep` (Ray tasks) and of
`coopmerge.search` (Tune trials) on a local cluster, against `coopmerge.ablation` on threads.

Each round runs N tiny runs one at a time (one CPU), so that the overhead per run is
(wall time - the runs' own time) / N: scheduling, moving the run's files through Ray, installing
them, and for Tune its trial bookkeeping. Rounds alternate the three drivers; the JSON holds every
round and the medians.

    python python/benchmarks/bench_sweep.py --runs 16 --rounds 3 --json docs/figures/sweep_overhead.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import ray

import coopmerge
from coopmerge.search import search
from coopmerge.sweep import sweep

STEPS = 2000  # a run of about 0.05 s: what is left of the wall time is overhead


def grid(runs: int) -> dict:
    return {
        "ablation": {
            "cells": [{"algo": "ddqn", "obs": "plain"}],
            "seeds": list(range(runs)),
            "eval_episodes": 5,
            "parallel": 1,
        },
        "train": {"steps": STEPS, "checkpoint_every": STEPS},
        "dqn": {"train_start": 500},
    }


def search_config(runs: int) -> dict:
    return {
        "search": {
            "trials": runs,
            "concurrent": 1,
            "eval_episodes": 5,
            "space": {"dqn.net.learning_rate": {"log_uniform": [1e-4, 1e-2]}},
        },
        "train": {"algo": "ddqn", "steps": STEPS},
        "dqn": {"train_start": 500},
    }


def local_round(runs: int, tmp: Path) -> dict:
    t0 = time.perf_counter()
    s = coopmerge.ablation(grid(runs), tmp / "local")
    wall = time.perf_counter() - t0
    work = sum(r["train_s"] + r["eval_s"] for r in s["runs"])
    return {"wall_s": wall, "work_s": work, "overhead_per_run_s": (wall - work) / runs}


def sweep_round(runs: int, tmp: Path) -> dict:
    t0 = time.perf_counter()
    s = sweep(grid(runs), tmp / "sweep", quiet=True)
    wall = time.perf_counter() - t0
    work = sum(r["run_s"] for r in s["sweep"]["runs"])
    return {"wall_s": wall, "work_s": work, "overhead_per_run_s": (wall - work) / runs}


def search_round(runs: int, tmp: Path) -> dict:
    t0 = time.perf_counter()
    r = search(search_config(runs), tmp / "search", quiet=True)
    wall = time.perf_counter() - t0
    work = sum(t["train_s"] + t["eval_s"] for t in r["trials"])
    return {"wall_s": wall, "work_s": work, "overhead_per_run_s": (wall - work) / runs}


def machine() -> str:
    """The CPU as `coopmerge bench` names it: model name, family and model, cores available."""
    info = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                k, _, v = line.partition(":")
                info.setdefault(k.strip(), v.strip())
    except OSError:
        return platform.machine()
    cores = len(os.sched_getaffinity(0))
    return (f"{info.get('model name', platform.machine())} (family {info.get('cpu family', '?')}, "
            f"model {info.get('model', '?')}), {cores} cores available")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--runs", type=int, default=16)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args()
    # One worker CPU, so the runs go one at a time; the cluster is started once, as a user's is.
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    rounds = {"local ablation (threads)": [], "sweep (Ray tasks)": [], "search (Tune trials)": []}
    fns = {
        "local ablation (threads)": local_round,
        "sweep (Ray tasks)": sweep_round,
        "search (Tune trials)": search_round,
    }
    try:
        for i in range(a.rounds):
            for name, fn in fns.items():
                with tempfile.TemporaryDirectory() as tmp:
                    r = fn(a.runs, Path(tmp))
                rounds[name].append(r)
                print(f"round {i + 1} {name}: {r['wall_s']:.2f} s for {a.runs} runs, "
                      f"{r['overhead_per_run_s'] * 1000:.0f} ms overhead per run", flush=True)
    finally:
        ray.shutdown()
    med = {k: statistics.median(r["overhead_per_run_s"] for r in v) for k, v in rounds.items()}
    for k, v in med.items():
        print(f"median overhead per run, {k}: {v * 1000:.0f} ms")
    if a.json is not None:
        a.json.write_text(json.dumps({
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "machine": machine(),
            "ray": ray.__version__,
            "runs_per_round": a.runs,
            "train_steps_per_run": STEPS,
            "rounds": rounds,
            "median_overhead_per_run_s": med,
        }, indent=2) + "\n")


if __name__ == "__main__":
    main()
