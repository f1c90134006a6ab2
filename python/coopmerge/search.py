"""Hyperparameter search with Ray Tune and Optuna's TPE sampler: each trial trains a policy with
`coopmerge.train` on the trial's settings and evaluates it greedily with `coopmerge.evaluate` on
the same seeded episodes; the search minimises a stated objective (by default collisions +
time-outs, in %) and writes the best settings as a run config `coopmerge train --config` takes.

    python -m coopmerge.search --config configs/search-pqn.toml --out runs/search-pqn [--address auto]

The config is a run config (`[train]`, `[pqn]`, `[dqn]`, `[drqn]`, `[scenario]`, as for
`coopmerge train`) with a `[search]` table:

    [search]
    trials = 16                  # Optuna trials
    concurrent = 2               # trials at once
    objective = "failure_pct"    # collision_pct + timeout_pct, minimised
    eval_episodes = 1000         # greedy evaluation episodes per trial
    eval_seed = 2019             # episode e starts from stream (eval_seed, e): the same for every trial
    seed = 0                     # the TPE sampler's seed
    cpus_per_trial = 1           # set it to train.threads

    [search.space]
    "pqn.lr" = { log_uniform = [1e-4, 3e-3] }
    "pqn.lambda" = { uniform = [0.5, 0.95] }
    "pqn.num_minibatches" = { choice = [4, 8, 16] }
    "pqn.epochs" = { int = [1, 4] }           # inclusive

Outputs in `--out`: `trials.csv` (one row per trial: settings, objective, metrics), `best.toml`
(the base config with the best trial's settings), `search.md`, `search.json`, and Tune's own
experiment directory `tune/` (which makes a rerun resume the search). Every trial trains with the
base config's `train.seed`, so trials differ only by their settings (common random numbers).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import tempfile
import time
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from coopmerge import _coopmerge
from coopmerge._config import overrides
from coopmerge._ray import import_ray, ray_session, write_atomic

__all__ = ["OBJECTIVES", "SearchError", "check_config", "load_config", "search", "main"]

PathLike = str | os.PathLike

# objective name -> (how to compute it from an evaluation summary, mode)
OBJECTIVES = {
    "failure_pct": (lambda s: s["collision_pct"] + s["timeout_pct"], "min"),
    "collision_pct": (lambda s: s["collision_pct"], "min"),
    "timeout_pct": (lambda s: s["timeout_pct"], "min"),
    "avg_steps": (lambda s: s["avg_steps"], "min"),
    "success_pct": (lambda s: s["success_pct"], "max"),
    "avg_return": (lambda s: s["avg_return"], "max"),
}

_SEARCH_DEFAULTS: dict[str, Any] = {
    "trials": 16,
    "concurrent": 2,
    "objective": "failure_pct",
    "eval_episodes": 1000,
    "eval_seed": 2019,
    "seed": 0,
    "cpus_per_trial": 1.0,
}
_DISTRIBUTIONS = ("uniform", "log_uniform", "int", "log_int", "choice")


class SearchError(RuntimeError):
    """The search could not finish; what finished is in its output directory."""


def _bad(msg: str) -> ValueError:
    return ValueError(f"search config: {msg}")


def load_config(config: PathLike | Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The `[search]` settings (defaults filled, checked) and the base run config's tables."""
    if isinstance(config, Mapping):
        tables = copy.deepcopy(dict(config))
    else:
        path = os.fspath(config)
        try:
            with open(path, "rb") as f:
                tables = tomllib.load(f)
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"invalid search config {path}: {e}") from None
    raw = tables.pop("search", None)
    if not isinstance(raw, Mapping):
        raise _bad("no [search] table (trials, objective, ... and [search.space])")
    settings = dict(_SEARCH_DEFAULTS)
    space = raw.get("space")
    for k, v in raw.items():
        if k == "space":
            continue
        if k not in _SEARCH_DEFAULTS:
            raise _bad(f"unknown key search.{k} (known: {', '.join(sorted(_SEARCH_DEFAULTS))}, space)")
        settings[k] = v
    if settings["objective"] not in OBJECTIVES:
        raise _bad(f"search.objective = {settings['objective']!r}: one of {', '.join(OBJECTIVES)}")
    for k in ("trials", "concurrent", "eval_episodes"):
        if not isinstance(settings[k], int) or isinstance(settings[k], bool) or settings[k] < 1:
            raise _bad(f"search.{k} must be an integer of at least 1, not {settings[k]!r}")
    for k in ("eval_seed", "seed"):
        if not isinstance(settings[k], int) or settings[k] < 0:
            raise _bad(f"search.{k} must be a non-negative integer, not {settings[k]!r}")
    if not isinstance(settings["cpus_per_trial"], (int, float)) or settings["cpus_per_trial"] <= 0:
        raise _bad(f"search.cpus_per_trial must be positive, not {settings['cpus_per_trial']!r}")
    if not isinstance(space, Mapping) or not space:
        raise _bad("[search.space] is missing or empty: give at least one dotted key, e.g. \"pqn.lr\" = { log_uniform = [1e-4, 1e-2] }")
    checked = {}
    for key, spec in space.items():
        checked[key] = _check_dimension(key, spec)
    settings["space"] = checked
    return settings, tables


def _check_dimension(key: str, spec: Any) -> dict[str, Any]:
    where = f"search.space.\"{key}\""
    if "." not in key:
        raise _bad(f"{where}: name a run config key with its table, e.g. \"pqn.{key}\"")
    if not isinstance(spec, Mapping) or len(spec) != 1:
        raise _bad(f"{where} must be one of {{ {' | '.join(f'{d} = [...]' for d in _DISTRIBUTIONS)} }}")
    (kind, args), = spec.items()
    if kind not in _DISTRIBUTIONS:
        raise _bad(f"{where}: unknown distribution {kind!r} (known: {', '.join(_DISTRIBUTIONS)})")
    if not isinstance(args, list) or not args:
        raise _bad(f"{where}.{kind} must be a non-empty list")
    if kind == "choice":
        return {kind: args}
    if len(args) != 2:
        raise _bad(f"{where}.{kind} must be [low, high]")
    lo, hi = args
    ints = kind in ("int", "log_int")
    ok = all(isinstance(x, int) and not isinstance(x, bool) for x in args) if ints else all(
        isinstance(x, (int, float)) and not isinstance(x, bool) for x in args
    )
    if not ok:
        raise _bad(f"{where}.{kind}: bounds must be {'integers' if ints else 'numbers'}, not {args!r}")
    if not lo < hi and not (ints and lo == hi):
        raise _bad(f"{where}.{kind}: low must be below high, not {args!r}")
    if kind.startswith("log") and lo <= 0:
        raise _bad(f"{where}.{kind}: bounds must be positive on a log scale, not {args!r}")
    return {kind: [lo, hi]}


def check_config(settings: Mapping[str, Any], base: Mapping[str, Any]) -> None:
    """The base config and every dimension at its bounds (each choice) must be a valid run
    config before any trial starts: a misspelt key or a value the learner refuses is named
    here, not in a worker."""
    try:
        _coopmerge.run_config_toml(None, overrides(base))
    except ValueError as e:
        raise _bad(f"the base run config: {e}") from None
    for key, spec in settings["space"].items():
        (kind, args), = spec.items()
        for value in args:
            try:
                _coopmerge.run_config_toml(None, overrides(trial_config(base, {key: value})))
            except ValueError as e:
                raise _bad(f"search.space.\"{key}\" = {value!r}: {e}") from None


def _tune_space(space: Mapping[str, Mapping[str, list]]):
    from ray import tune

    out = {}
    for key, spec in space.items():
        (kind, args), = spec.items()
        if kind == "uniform":
            out[key] = tune.uniform(*args)
        elif kind == "log_uniform":
            out[key] = tune.loguniform(*args)
        elif kind == "int":
            out[key] = tune.randint(args[0], args[1] + 1)  # inclusive, where Tune's is not
        elif kind == "log_int":
            out[key] = tune.lograndint(args[0], args[1] + 1)
        else:
            out[key] = tune.choice(args)
    return out


def _set_dotted(tables: dict[str, Any], key: str, value: Any) -> None:
    *path, last = key.split(".")
    node = tables
    for p in path:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise _bad(f"{key}: {p} is not a table")
    node[last] = value


def _plain(value: Any) -> Any:
    """numpy scalars (Optuna's and Tune's samples) as Python numbers."""
    if hasattr(value, "item") and not isinstance(value, (list, dict, str)):
        return value.item()
    return value


def trial_config(base: Mapping[str, Any], params: Mapping[str, Any]) -> dict[str, Any]:
    """The run config of a trial: the base tables with the trial's settings."""
    tables = copy.deepcopy(dict(base))
    for k, v in params.items():
        _set_dotted(tables, k, _plain(v))
    return tables


def run_trial(base: Mapping[str, Any], params: Mapping[str, Any], settings: Mapping[str, Any], verbose: bool = False) -> dict[str, Any]:
    """Train and evaluate one trial (where Ray placed it): `coopmerge.train` in a temporary
    directory, then `coopmerge.evaluate` of its policy on the search's episodes."""
    from coopmerge.api import evaluate, train

    tables = trial_config(base, params)
    resolved = tomllib.loads(_coopmerge.run_config_toml(None, overrides(tables)))
    t0 = time.time()
    with tempfile.TemporaryDirectory(prefix="coopmerge-trial-") as tmp:
        report = train(tables, out=Path(tmp) / "run", verbose=verbose, **{"train.final_eval_episodes": 0})
        train_s = time.time() - t0
        t1 = time.time()
        summary = evaluate(
            Path(tmp) / "run" / "policy.safetensors",
            obs=resolved["train"]["obs"],
            episodes=settings["eval_episodes"],
            seed=settings["eval_seed"],
            threads=max(1, int(settings["cpus_per_trial"])),
            config=resolved["scenario"],
        )
    fn, _ = OBJECTIVES[settings["objective"]]
    return {
        "objective": fn(summary),
        "collision_pct": summary["collision_pct"],
        "avg_steps": summary["avg_steps"],
        "timeout_pct": summary["timeout_pct"],
        "success_pct": summary["success_pct"],
        "avg_return": summary["avg_return"],
        "env_steps": report.get("env_steps"),
        "train_s": train_s,
        "eval_s": time.time() - t1,
    }


def _trainable(config: dict[str, Any], base=None, settings=None, verbose=False) -> None:
    from ray import tune

    tune.report(run_trial(base, config, settings, verbose))


def _claim(out: Path, text: str) -> None:
    """Keep `out` for one search: its config is stored there, and another config is refused."""
    out.mkdir(parents=True, exist_ok=True)
    saved = out / "search-config.json"
    if saved.exists():
        if saved.read_text() != text:
            raise ValueError(f"{out} holds a search with another config; use another --out")
    else:
        write_atomic(saved, text)


def search(
    config: PathLike | Mapping[str, Any],
    out: PathLike,
    *,
    address: str | None = None,
    num_cpus: int | None = None,
    trials: int | None = None,
    verbose: bool = False,
    quiet: bool = False,
) -> dict[str, Any]:
    """Run the search `config` (a TOML path or its tables as a dict: `[search]` and the base run
    config) with Ray Tune and Optuna's TPE sampler, writing `out`; `trials` overrides
    `search.trials`. `address` joins a Ray cluster as in `coopmerge.sweep.sweep`. Rerunning
    with the same config resumes the search from Tune's experiment state. Returns the best
    trial (settings, objective, metrics) and the paths written."""
    import_ray()
    try:
        from ray import tune
        from ray.tune.search.optuna import OptunaSearch
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("coopmerge.search needs Ray Tune and Optuna: pip install 'coopmerge[ray]'") from e

    settings, base = load_config(config)
    if trials is not None:
        if trials < 1:
            raise _bad(f"trials must be at least 1, not {trials}")
        settings["trials"] = trials
    check_config(settings, base)
    out = Path(out).resolve()
    _claim(out, json.dumps({"search": settings, "base": base}, indent=2, sort_keys=True) + "\n")
    metric, mode = "objective", OBJECTIVES[settings["objective"]][1]

    def say(line: str) -> None:
        if not quiet:
            print(line, file=sys.stderr, flush=True)

    t0 = time.time()
    with ray_session(address, num_cpus, None, verbose):
        trainable = tune.with_resources(
            tune.with_parameters(
                _trainable,
                base=base,
                settings={k: v for k, v in settings.items() if k != "space"},
                verbose=verbose,
            ),
            {"cpu": settings["cpus_per_trial"]},
        )
        param_space = _tune_space(settings["space"])
        experiment = out / "tune"
        if tune.Tuner.can_restore(experiment / "search"):
            say(f"search: resuming {experiment / 'search'}")
            tuner = tune.Tuner.restore(str(experiment / "search"), trainable=trainable, resume_errored=True)
        else:
            searcher = OptunaSearch(metric=metric, mode=mode, seed=settings["seed"])
            tuner = tune.Tuner(
                trainable,
                param_space=param_space,
                tune_config=tune.TuneConfig(
                    metric=metric,
                    mode=mode,
                    search_alg=searcher,
                    num_samples=settings["trials"],
                    max_concurrent_trials=settings["concurrent"],
                    reuse_actors=True,
                ),
                run_config=tune.RunConfig(name="search", storage_path=str(experiment), verbose=1 if verbose else 0),
            )
        goal = "minimising" if mode == "min" else "maximising"
        say(
            f"search: {settings['trials']} trials of {', '.join(settings['space'])}, "
            f"{settings['concurrent']} at a time, {goal} {settings['objective']}"
        )
        grid = tuner.fit()
    wall = time.time() - t0
    rows = []
    errors = []
    for r in grid:
        params = {k: _plain(r.config[k]) for k in settings["space"]}
        if r.error is not None or "objective" not in (r.metrics or {}):
            errors.append(f"{params}: {str(r.error).strip().splitlines()[-1] if r.error else 'no result'}")
            continue
        m = r.metrics
        rows.append({"trial_id": m.get("trial_id"), **params, **{k: m[k] for k in (
            "objective", "collision_pct", "avg_steps", "timeout_pct", "success_pct", "avg_return", "train_s", "eval_s")}})
    if not rows:
        raise SearchError("no trial finished:\n" + "\n".join(errors))
    rows.sort(key=lambda r: (r["objective"] if mode == "min" else -r["objective"], str(r["trial_id"])))
    best = rows[0]
    best_params = {k: best[k] for k in settings["space"]}
    written = _write_results(out, settings, base, rows, best_params, wall, errors)
    say(f"search: done in {wall:.1f} s; best {settings['objective']} = {best['objective']:.3f} with {best_params}; {written['best_toml']}")
    return {"best": best, "best_params": best_params, "trials": rows, "errors": errors, "wall_s": wall, **written}


def _fmt(v: Any) -> str:
    """A table cell: 4 significant digits."""
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _csv_cell(v: Any) -> str:
    """A CSV cell: floats exactly (repr round-trips), as best.toml holds them."""
    return repr(v) if isinstance(v, float) else str(v)


def _write_results(out: Path, settings, base, rows, best_params, wall, errors) -> dict[str, str]:
    keys = list(rows[0])
    csv = ",".join(keys) + "\n" + "".join(",".join(_csv_cell(r[k]) for k in keys) + "\n" for r in rows)
    write_atomic(out / "trials.csv", csv)
    best_tables = trial_config(base, best_params)
    header = (
        f"# The best of {len(rows)} trials of coopmerge.search ({settings['objective']} = "
        f"{rows[0]['objective']:.4g} on {settings['eval_episodes']} episodes, seed {settings['eval_seed']}).\n"
        f"# coopmerge train --config {out / 'best.toml'}\n"
    )
    text = header + _coopmerge.toml_of_json(json.dumps(best_tables))
    best_path = out / "best.toml"
    write_atomic(best_path, text)
    _coopmerge.run_config_toml(os.fspath(best_path), [])  # what `coopmerge train --config` reads
    md = [
        f"# coopmerge search\n\n{len(rows)} trials ({len(errors)} failed), {settings['concurrent']} at a time, "
        f"{wall:.0f} s; {settings['objective']} on {settings['eval_episodes']} greedy episodes (seed "
        f"{settings['eval_seed']}), sorted best first.\n",
        "| " + " | ".join(keys) + " |",
        "|" + "---|" * len(keys),
    ]
    md += ["| " + " | ".join(_fmt(r[k]) for k in keys) + " |" for r in rows]
    write_atomic(out / "search.md", "\n".join(md) + "\n")
    write_atomic(
        out / "search.json",
        json.dumps({"settings": settings, "trials": rows, "errors": errors, "wall_s": wall,
                    "best_params": best_params}, indent=2, default=str) + "\n",
    )
    return {"best_toml": str(best_path), "trials_csv": str(out / "trials.csv")}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m coopmerge.search",
        description="Hyperparameter search with Ray Tune and Optuna over a coopmerge run config; "
        "writes the best settings as a config `coopmerge train --config` takes.",
    )
    p.add_argument("--config", required=True, help="run config TOML with a [search] table")
    p.add_argument("--out", required=True, help="output directory; rerun to resume")
    p.add_argument("--address", default=None, help="the Ray cluster to join; default: start a local one")
    p.add_argument("--trials", type=int, default=None, help="override search.trials")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local cluster started without --address")
    p.add_argument("--verbose", action="store_true")
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    try:
        result = search(a.config, a.out, address=a.address, num_cpus=a.num_cpus, trials=a.trials,
                        verbose=a.verbose, quiet=a.quiet)
    except (ValueError, OSError, SearchError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(Path(result["best_toml"]).read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
