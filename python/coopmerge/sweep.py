"""The ablation grid on a Ray cluster: every (cell, seed) of a `coopmerge ablation` config runs as
a Ray task, and the driver writes the same directory, `ablation.csv` and report as
`coopmerge ablation` does on one machine.

    python -m coopmerge.sweep --config configs/belief-vs-memory.toml --out runs/bvm --address auto

Each task trains and evaluates one run in a temporary directory of its worker with the library
function `coopmerge ablation` calls for it (`coopmerge::experiment::ablation::run_one`: the
training of `coopmerge.train`, then the greedy evaluation on the grid's episodes), and returns
the run directory's files (policy, `metrics.csv`, `eval.json`, config, learning curves; not the
resumption checkpoints) through Ray's object store, so workers need no shared file system. The
driver moves each run into `DIR/runs/NAME/` with one rename as it arrives, so `DIR` never holds a
partial run, and rerunning the command skips every finished run. A task whose worker or node
dies is retried by Ray (`max_retries`) and, training being deterministic, gives the same bits on
its second try. A run made on the cluster is bit-identical to the same run made locally.

See docs/python.md, "Sweeps on a Ray cluster".
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import socket
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from coopmerge import _coopmerge
from coopmerge._ray import import_ray, ray_session, write_atomic
from coopmerge.api import _sources

__all__ = ["SweepError", "sweep", "main"]

PathLike = str | os.PathLike

# The run directory's resumption checkpoints stay on the worker: a finished run needs none, and a
# DRQN checkpoint holds its replay buffer (about 100 MB).
_LOCAL_ONLY = ("checkpoints",)


class SweepError(RuntimeError):
    """Some runs of a sweep failed; the finished ones are in the output directory."""


_BUILD_ID: str | None = None


def build_id() -> str:
    """The SHA-256 of this process's compiled module: the driver and every worker must run the
    same build, or a run made on the cluster would not be the run made here."""
    global _BUILD_ID
    if _BUILD_ID is None:
        with open(_coopmerge.__file__, "rb") as f:
            _BUILD_ID = hashlib.sha256(f.read()).hexdigest()
    return _BUILD_ID


def run_in_worker(
    config_toml: str, cell: int, seed: int, name: str, verbose: bool = False, scratch: str | None = None
) -> dict[str, Any]:
    """One run of the grid, where Ray placed it: trained and evaluated in a temporary directory
    (under `scratch`, default the node's temporary directory), returned as its evaluation and
    its files (relative path -> bytes). A worker killed in the middle leaves that directory
    behind, named after its run and process."""
    started = time.time()
    if scratch is not None:
        os.makedirs(scratch, exist_ok=True)
    prefix = f"coopmerge-sweep-{name}-pid{os.getpid()}-"
    with tempfile.TemporaryDirectory(prefix=prefix, dir=scratch) as tmp:
        evaluation = json.loads(_coopmerge.ablation_run(config_toml, cell, seed, tmp, verbose))
        run = Path(tmp) / "runs" / name
        files = {}
        for path in sorted(run.rglob("*")):
            rel = path.relative_to(run)
            if path.is_file() and rel.parts[0] not in _LOCAL_ONLY:
                files[rel.as_posix()] = path.read_bytes()
    try:
        import ray

        node = ray.get_runtime_context().get_node_id()
    except Exception:  # run outside Ray (tests, a debugger)
        node = None
    return {
        "eval": evaluation,
        "files": files,
        "host": socket.gethostname(),
        "node_id": node,
        "pid": os.getpid(),
        "build_id": build_id(),
        "started": started,
        "run_s": time.time() - started,
    }


def _install(runs: Path, name: str, files: Mapping[str, bytes]) -> None:
    """Put a finished run's files in `runs/name/` atomically: written and synced in a hidden
    sibling, then renamed into place (an unfinished directory of a local run is replaced)."""
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.incoming-", dir=runs))
    for rel, data in files.items():
        path = tmp / rel
        if tmp.resolve() not in path.resolve().parents:
            raise SweepError(f"{name}: a worker returned a file outside its run directory: {rel}")
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    final = runs / name
    stale = None
    if final.exists():
        stale = runs / f".{name}.stale-{uuid.uuid4().hex}"
        os.rename(final, stale)
    os.rename(tmp, final)
    dir_fd = os.open(runs, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    if stale is not None:
        shutil.rmtree(stale, ignore_errors=True)


def _clean_leftovers(runs: Path) -> None:
    """Remove what a driver killed while installing a run left behind (never a finished run)."""
    if runs.is_dir():
        for p in runs.iterdir():
            if p.name.startswith(".") and (".incoming-" in p.name or ".stale-" in p.name):
                shutil.rmtree(p, ignore_errors=True)


def _write_json(path: Path, value: Any) -> None:
    write_atomic(path, json.dumps(value, indent=2) + "\n")


def sweep(
    config: PathLike | Mapping[str, Any],
    out: PathLike,
    *,
    address: str | None = None,
    cpus_per_run: float = 1.0,
    max_retries: int = 3,
    num_cpus: int | None = None,
    runtime_env: Mapping[str, Any] | None = None,
    verbose: bool = False,
    quiet: bool = False,
    on_result: Callable[[dict[str, Any]], None] | None = None,
    worker_scratch: PathLike | None = None,
    sets: Sequence[str] = (),
    command: str | None = None,
    **values: Any,
) -> dict[str, Any]:
    """Run the ablation grid `config` (a `coopmerge ablation` TOML, or its tables as a dict) on
    Ray, writing `out` as `coopmerge ablation --config ... --out out` would.

    Args:
        address: the Ray cluster (`"auto"`, `"ray://head:10001"`, `"HOST:6379"`); None connects to
            the cluster this process already joined, else starts a local one (`num_cpus` CPUs).
        cpus_per_run: the CPUs Ray reserves for each run (a run trains on one thread).
        max_retries: how often Ray reruns a task whose worker or node died.
        runtime_env: Ray's runtime environment for the workers (for instance
            `{"pip": ["/path/to/coopmerge-0.1.0-...whl"]}`), when the package is not installed
            on the nodes.
        verbose: the workers' training progress (in the workers' logs, forwarded by Ray).
        quiet: no progress lines on stderr.
        on_result: called in the driver with each finished run's record, as it is installed.
        worker_scratch: where on each node a worker trains its run (a local disk with room for
            the checkpoints; default the node's temporary directory).
        sets: `KEY=VALUE` strings, exactly as `coopmerge ablation --set`, applied after `values`.
        command: the command line recorded in `out/command.txt` and the report.
        **values: dotted-key overrides, as `--set` (`sweep(cfg, out, **{"train.steps": 1000})`);
            an undotted key names a key of `[ablation]`.

    Returns the summary `coopmerge ablation` returns (report Markdown and every run's
    evaluation) with `sweep`: the per-run records (node, host, run time). Rerun with the same
    config to resume; a directory holding another grid is refused (ValueError). Raises
    SweepError, naming each run that failed, when some did; the finished ones are kept.
    """
    import_ray()  # before any file is written: a missing Ray is said at once
    out = Path(out)
    file, value_sets = _sources(config, values, "ablation")
    sets = value_sets + list(sets)
    if command is None:
        command = "coopmerge.sweep (Python)"
    plan = json.loads(_coopmerge.ablation_prepare(os.fspath(out), file, sets, command))
    config_toml = plan["config_toml"]
    runs_dir = out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    _clean_leftovers(runs_dir)
    todo = [r for r in plan["runs"] if not r["finished"]]
    total = len(plan["runs"])

    def say(line: str) -> None:
        if not quiet:
            print(line, file=sys.stderr, flush=True)

    say(f"sweep: {total} runs, {total - len(todo)} finished earlier, {len(todo)} to run on Ray")
    records: list[dict[str, Any]] = []
    failures: list[str] = []
    t0 = time.time()
    # A rerun with every run finished needs no cluster.
    if todo:
        with ray_session(address, num_cpus, runtime_env, verbose) as ray:
            task = ray.remote(run_in_worker).options(
                num_cpus=cpus_per_run, max_retries=max_retries, retry_exceptions=False
            )
            pending = {}
            for r in todo:
                scratch = None if worker_scratch is None else os.fspath(worker_scratch)
                ref = task.remote(config_toml, r["cell"], r["seed"], r["name"], verbose, scratch)
                pending[ref] = (r, time.time())
            done = total - len(todo)
            mine = build_id()
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                ref = ready[0]
                r, submitted = pending.pop(ref)
                label = f"{r['cell_name']} seed {r['seed']}"
                try:
                    res = ray.get(ref)
                except Exception as e:  # the task's error, or its worker's death after the retries
                    failures.append(f"{label}: {type(e).__name__}: {_short(e)}")
                    say(f"sweep: {label} FAILED: {_short(e)}")
                    continue
                if res["build_id"] != mine:
                    failures.append(
                        f"{label}: the worker on {res['host']} runs another build of coopmerge "
                        f"(module sha256 {res['build_id'][:12]}, here {mine[:12]}); install the same "
                        "wheel on every node"
                    )
                    continue
                _install(runs_dir, r["name"], res["files"])
                done += 1
                e = res["eval"]
                record = {
                    "name": r["name"],
                    "cell": r["cell_name"],
                    "seed": r["seed"],
                    "host": res["host"],
                    "node_id": res["node_id"],
                    "pid": res["pid"],
                    "run_s": res["run_s"],
                    "train_s": e["train_s"],
                    "eval_s": e["eval_s"],
                    "submitted_to_installed_s": time.time() - submitted,
                    "bytes": sum(len(b) for b in res["files"].values()),
                }
                records.append(record)
                say(
                    f"sweep: [{done}/{total}] {label}: collisions {e['collision_pct']:.1f} %, steps "
                    f"{e['avg_steps']:.2f}, time-outs {e['timeout_pct']:.1f} % "
                    f"({res['host']}, {res['run_s']:.1f} s)"
                )
                if on_result is not None:
                    on_result(record)
    wall = time.time() - t0
    # sweep.json: where every run of the grid ran, over all the sessions that made them.
    log_path = out / "sweep.json"
    earlier = {"sessions": [], "runs": []}
    if log_path.exists():
        try:
            earlier = json.loads(log_path.read_text())
        except json.JSONDecodeError:
            pass  # a corrupt log loses only the earlier sessions' placement records
    mine_names = {r["name"] for r in records}
    sweep_log = {
        "sessions": earlier.get("sessions", []) + [{"command": command, "wall_s": wall, "runs": len(records)}],
        "runs": [r for r in earlier.get("runs", []) if r.get("name") not in mine_names] + records,
    }
    _write_json(log_path, sweep_log)
    if failures:
        raise SweepError(
            f"{len(failures)} of {len(todo)} run(s) failed (the {total - len(failures)} others are "
            f"in {out}; rerun to retry the failed ones):\n" + "\n".join(failures)
        )
    summary = json.loads(_coopmerge.ablation_report(config_toml, os.fspath(out), command))
    summary["sweep"] = {"command": command, "wall_s": wall, "runs": records}
    say(f"sweep: done in {wall:.1f} s; {out / 'ablation.md'}")
    return summary


def _short(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    # Ray's task errors carry the worker's traceback; its last line is the error itself.
    return text[-1] if text else type(e).__name__


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m coopmerge.sweep",
        description="Run a `coopmerge ablation` grid on a Ray cluster: the same directory, "
        "ablation.csv and report as the local command. Rerun to resume.",
    )
    p.add_argument("--config", required=True, help="the grid (a `coopmerge ablation` TOML)")
    p.add_argument("--out", required=True, help="output directory; rerun with the same config to resume")
    p.add_argument(
        "--address",
        default=None,
        help="the Ray cluster to join ('auto', 'HOST:6379', 'ray://HOST:10001'); default: start a local one",
    )
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value by its dotted key, as `coopmerge ablation --set` (repeatable)",
    )
    p.add_argument("--cpus-per-run", type=float, default=1.0, help="CPUs Ray reserves per run (default 1)")
    p.add_argument("--max-retries", type=int, default=3, help="retries of a run whose worker died (default 3)")
    p.add_argument("--num-cpus", type=int, default=None, help="CPUs of the local cluster started without --address")
    p.add_argument("--runtime-env", default=None, metavar="JSON", help="Ray runtime_env for the workers, as JSON")
    p.add_argument("--worker-scratch", default=None, metavar="DIR", help="where on each node a worker trains its run (default: the node's temporary directory)")
    p.add_argument("--verbose", action="store_true", help="forward the workers' training progress")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    runtime_env = None
    if args.runtime_env is not None:
        try:
            runtime_env = json.loads(args.runtime_env)
        except json.JSONDecodeError as e:
            print(f"error: --runtime-env is not JSON: {e}", file=sys.stderr)
            return 2
    command = "python -m coopmerge.sweep " + " ".join(sys.argv[1:] if argv is None else argv)
    try:
        summary = sweep(
            args.config,
            args.out,
            sets=args.sets,
            address=args.address,
            cpus_per_run=args.cpus_per_run,
            max_retries=args.max_retries,
            num_cpus=args.num_cpus,
            runtime_env=runtime_env,
            worker_scratch=args.worker_scratch,
            verbose=args.verbose,
            quiet=args.quiet,
            command=command,
        )
    except (ValueError, OSError, SweepError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(summary["markdown"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
