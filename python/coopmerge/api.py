"""Training, evaluation, the paper's reproduction and the ablation grid from Python: the same
library functions the CLI's `train`, `eval`, `reproduce` and `ablation` call (coopmerge::experiment), with the GIL released
while they run, returning the summaries the CLI prints as dicts."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from typing import Any

from coopmerge import _coopmerge
from coopmerge._config import overrides, scenario_json

__all__ = ["train", "evaluate", "reproduce", "ablation"]

PathLike = str | os.PathLike


def _path(p: PathLike | None) -> str | None:
    return None if p is None else os.fspath(p)


def _sources(config, values: Mapping[str, Any], table: str | None) -> tuple[str | None, list[str]]:
    """A config (TOML path, or its tables as a dict) and keyword overrides as the CLI's
    `--config FILE` and `--set KEY=VALUE` list; an undotted keyword names a key of `table`."""
    file = None
    sets: list[str] = []
    if isinstance(config, Mapping):
        sets += overrides(config)
    else:
        file = _path(config)
    for k, v in values.items():
        key = k if "." in k or table is None else f"{table}.{k}"
        sets += overrides({key: v})
    return file, sets


def train(
    config: PathLike | Mapping[str, Any] | None = None,
    out: PathLike | None = None,
    *,
    resume: PathLike | None = None,
    verbose: bool = False,
    **values: Any,
) -> dict[str, Any]:
    """Train a policy, as `coopmerge train` does, and return its JSON report.

    Args:
        config: a run config TOML file (`configs/*.toml`), or its tables as a dict
            ({"train": {"algo": "pqn", "steps": 100000}, "pqn": {...}}).
        out: the run directory (default runs/merge-v0__ALGO__OBS__seedK__UNIXTIME).
        resume: continue the interrupted run in this directory instead.
        verbose: print progress to stderr.
        **values: dotted-key overrides applied last, as `--set`:
            `train(algo="pqn")` is short for `train.algo`; `train(**{"pqn.lr": 1e-3})`.

    A misspelt key or a bad value raises ValueError naming it.
    """
    file, sets = _sources(config, values, "train")
    if resume is not None and (config is not None or values or out is not None):
        raise ValueError("resume continues a run as it was configured: give only resume")
    report = _coopmerge.train_json(file, sets, _path(out), _path(resume), "coopmerge.train (Python)", verbose)
    return json.loads(report)


def evaluate(
    policy: str | os.PathLike,
    *,
    obs: str = "plain",
    episodes: int = 1000,
    seed: int = 0,
    threads: int = 1,
    traffic: str | None = None,
    belief: str | None = None,
    config: Mapping[str, Any] | PathLike | None = None,
    planner: Mapping[str, Any] | None = None,
    shield: bool | Mapping[str, Any] | None = None,
    verbose: bool = False,
) -> dict[str, Any]:
    """Evaluate a policy on seeded episodes with the paper's metrics, as `coopmerge eval`.

    `policy` is "keep", "random", a planner ("mcts-fo", "mcts-c0", "mcts-c0.5", "mcts-c1",
    belief MCTS "mcts-belief", or "mcts-guided" / "mcts-belief-guided" with
    `planner={"guide": PATH}`) or a Q-network file (`policy.safetensors` of a run). `shield`
    puts the safety shield around it: True for its defaults, or a dict of its settings
    ({"kind": "hypotheses" | "worst-case" | "reference", "horizon": 6, ...}). Episode e starts
    from stream (seed, e), whatever the threads. Returns the summary `coopmerge eval --json`
    prints (collision, time-out and goal rates with 95 % intervals, steps, the shield's
    decisions, ...).
    """
    request: dict[str, Any] = {
        "policy": os.fspath(policy),
        "obs": obs,
        "episodes": episodes,
        "seed": seed,
        "threads": threads,
    }
    if planner is not None:
        request["planner"] = dict(planner)
    if shield:
        request["shield"] = {} if shield is True else dict(shield)
    report = _coopmerge.evaluate_json(json.dumps(request), scenario_json(config), traffic, belief, verbose)
    return json.loads(report)


def reproduce(
    out: PathLike = "runs/reproduce",
    *,
    quick: bool = False,
    config: PathLike | Mapping[str, Any] | None = None,
    verbose: bool = False,
    **values: Any,
) -> dict[str, Any]:
    """Reproduce the paper's table and figures in `out`, as `coopmerge reproduce` does
    (`quick`: the reduced budget). `config` is an experiment TOML or its tables as a dict,
    `values` overrides (`reproduce(seeds=3)` is `reproduce.seeds`; dotted keys for other
    tables: `reproduce(**{"quick.steps": 100_000})`). An interrupted run
    resumes. Returns the rows, the Markdown table and the wall time."""
    file, sets = _sources(config, values, "reproduce")
    summary = _coopmerge.reproduce_json(os.fspath(out), file, sets, quick, "coopmerge.reproduce (Python)", verbose)
    return json.loads(summary)


def ablation(
    config: PathLike | Mapping[str, Any],
    out: PathLike,
    *,
    verbose: bool = False,
    **values: Any,
) -> dict[str, Any]:
    """Run an ablation grid on this machine, as `coopmerge ablation --config ... --out out`:
    every (cell, seed) trained and evaluated, `ablation.parallel` at a time, then `ablation.csv`,
    `ablation-timings.csv` and `ablation.md` written. `config` is a grid TOML or its tables as a
    dict; `values` override it (`ablation(cfg, out, seeds=[0, 1])` is `ablation.seeds`). Rerun to
    resume. `coopmerge.sweep.sweep` runs the same grid on a Ray cluster. Returns the report's
    Markdown and every run's evaluation."""
    file, sets = _sources(config, values, "ablation")
    summary = _coopmerge.ablation_json(os.fspath(out), file, sets, "coopmerge.ablation (Python)", verbose)
    return json.loads(summary)
