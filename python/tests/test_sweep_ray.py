"""The ablation grid and the hyperparameter search on a real multi-node Ray cluster on this
machine (a head with no CPUs, so every run goes to a worker node, and two worker nodes of one
CPU): the grid gives the same ablation.csv as the local `coopmerge ablation`, also when a worker
node is killed in the middle of it, a rerun resumes, and a tiny Tune + Optuna search writes a
config `coopmerge train --config` loads."""

import csv
import io
import json
import os
import shutil
import signal
import time
import tomllib
from pathlib import Path

import pytest
import ray
from ray.cluster_utils import Cluster

import coopmerge
from coopmerge.search import check_config, load_config, search
from coopmerge.sweep import SweepError, sweep

from conftest import run_cli

# 2 cells x 2 seeds; each run takes about half a second, long enough for a node to die under
# one (the kill waits until a worker is seen training).
GRID = """
[ablation]
cells = [{ algo = "ddqn", obs = "plain" }, { algo = "dqn", obs = "belief" }]
seeds = [0, 1]
eval_episodes = 20
parallel = 2
[train]
steps = 20000
checkpoint_every = 10000
[dqn]
train_start = 500
"""

# What a run's metrics.csv measures of the machine rather than of the run.
WALL_COLUMNS = {"time/env_sps", "wall_s"}


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "include_dashboard": False})
    nodes = [c.add_node(num_cpus=1) for _ in range(2)]
    ray.init(address=c.address, log_to_driver=False)
    c.wait_for_nodes()
    try:
        yield c, nodes
    finally:
        ray.shutdown()
        c.shutdown()


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    """The grid run by the CLI on this machine: the reference the cluster's runs must equal."""
    d = tmp_path_factory.mktemp("local")
    (d / "grid.toml").write_text(GRID)
    run_cli("ablation", "--config", str(d / "grid.toml"), "--out", str(d / "out"))
    return d


def descendants(pid: int) -> list[int]:
    """The processes below `pid`, from /proc."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            children.setdefault(ppid, []).append(int(entry))
    out, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def metrics_without_wall_times(path: Path) -> list[dict]:
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    return [{k: v for k, v in r.items() if k not in WALL_COLUMNS} for r in rows]


def assert_same_runs(a: Path, b: Path) -> None:
    assert (a / "ablation.csv").read_bytes() == (b / "ablation.csv").read_bytes()
    names = sorted(p.name for p in (a / "runs").iterdir())
    assert names == sorted(p.name for p in (b / "runs").iterdir()) and len(names) == 4
    for name in names:
        for f in ("policy.safetensors", "config.toml", "ablation-eval.json"):
            assert (a / "runs" / name / f).is_file(), f"{name}/{f}"
        assert (a / "runs" / name / "policy.safetensors").read_bytes() == (
            b / "runs" / name / "policy.safetensors"
        ).read_bytes(), name
        assert metrics_without_wall_times(a / "runs" / name / "metrics.csv") == metrics_without_wall_times(
            b / "runs" / name / "metrics.csv"
        ), name


def names_of(out: Path) -> list[str]:
    return sorted(p.name for p in (out / "runs").iterdir())


def assert_nothing_partial(out: Path) -> None:
    hidden = [p for p in out.rglob("*") if p.name.startswith(".")]
    assert hidden == [], hidden
    for run in (out / "runs").iterdir():
        assert (run / "ablation-eval.json").is_file() and (run / "policy.safetensors").is_file(), run


def test_grid_on_the_cluster_matches_the_local_ablation_and_resumes(cluster, local, tmp_path):
    out = tmp_path / "ray"
    summary = sweep(local / "grid.toml", out, quiet=True)
    assert_same_runs(out, local / "out")
    assert_nothing_partial(out)
    # The report is the local one but for the command line it names.
    strip = lambda p: [l for l in p.read_text().splitlines() if not l.startswith("`")]  # noqa: E731
    assert strip(out / "ablation.md") == strip(local / "out" / "ablation.md")
    # The runs went to both worker nodes (the head has no CPUs), never to the head.
    _, nodes = cluster
    used = {r["node_id"] for r in summary["sweep"]["runs"]}
    assert used == {n.node_id for n in nodes}, used
    # The checkpoints stay on the workers; what a finished run needs travels.
    assert not (out / "runs" / "ddqn-plain-seed0" / "checkpoints").exists()

    # A rerun keeps every finished run; a removed run is the only one made again.
    csv_before = (out / "ablation.csv").read_bytes()
    again = sweep(local / "grid.toml", out, quiet=True)
    assert again["sweep"]["runs"] == []
    shutil.rmtree(out / "runs" / "dqn-belief-seed1")
    third = sweep(local / "grid.toml", out, quiet=True)
    assert [r["name"] for r in third["sweep"]["runs"]] == ["dqn-belief-seed1"]
    assert (out / "ablation.csv").read_bytes() == csv_before
    log = json.loads((out / "sweep.json").read_text())
    assert len(log["sessions"]) == 3 and sorted(r["name"] for r in log["runs"]) == names_of(local / "out")


def test_a_worker_node_killed_mid_grid_loses_nothing(cluster, local, tmp_path):
    c, nodes = cluster
    out = tmp_path / "ray-kill"
    scratch = tmp_path / "scratch"
    killed = []

    def kill_a_busy_node(record):
        # At the first result, wait until a node is training a run (its worker's scratch
        # directory names the worker's pid), then kill that node as a crashed machine: every
        # process on it at once, its workers first (Ray's remove_node kills only the node's
        # daemons, and an orphaned worker would finish its run). Then add a fresh node, as an
        # autoscaler would.
        if killed:
            return
        deadline = time.time() + 30
        victim = None
        while victim is None and time.time() < deadline:
            running = {int(p.name.split("-pid")[1].split("-")[0]) for p in scratch.glob("coopmerge-sweep-*")}
            for n in nodes:
                workers = descendants(n.all_processes["raylet"][0].process.pid)
                if running & set(workers):
                    victim = (n, workers)
                    break
            else:
                time.sleep(0.02)
        assert victim is not None, "no node was training a run"
        node, workers = victim
        for pid in workers:
            os.kill(pid, signal.SIGKILL)
        c.remove_node(node, allow_graceful=False)
        killed.append(node.node_id)
        nodes.remove(node)
        nodes.append(c.add_node(num_cpus=1))

    summary = sweep(local / "grid.toml", out, on_result=kill_a_busy_node, worker_scratch=scratch, quiet=True)
    assert killed, "no run finished"
    # The run in flight on the killed node left its worker's directory behind (the others
    # cleaned theirs up), and Ray ran it again elsewhere.
    left = [p.name for p in scratch.iterdir()]
    assert len(left) == 1 and left[0].startswith("coopmerge-sweep-"), left
    records = summary["sweep"]["runs"]
    assert sorted(r["name"] for r in records) == sorted(p.name for p in (local / "out" / "runs").iterdir())
    # (the first result may have come from the node killed after it; none came from it later)
    assert not any(r["node_id"] == killed[0] for r in records[1:])
    assert_same_runs(out, local / "out")
    assert_nothing_partial(out)


def test_runs_failing_in_their_workers_are_named_and_not_retried(cluster, local, tmp_path):
    # Every worker fails before training (its scratch directory cannot be made): a failure of
    # the run itself, which Ray does not retry and the sweep reports run by run.
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    out = tmp_path / "failing"
    with pytest.raises(SweepError, match="4 of 4 run") as err:
        sweep(local / "grid.toml", out, worker_scratch=blocker / "scratch", max_retries=3, quiet=True)
    for name in ("ddqn-plain seed 0", "ddqn-plain seed 1", "dqn-belief seed 0", "dqn-belief seed 1"):
        assert name in str(err.value)
    assert list((out / "runs").iterdir()) == [] and not (out / "ablation.csv").exists()


def test_sweep_refuses_bad_grids_and_foreign_directories_by_name(tmp_path):
    out = tmp_path / "bad"
    with pytest.raises(ValueError, match="bogus"):
        sweep({"ablation": {"bogus": 1}}, out, quiet=True)
    assert not (out / "runs").exists()
    (tmp_path / "grid.toml").write_text(GRID)
    coopmerge_dir = tmp_path / "other"
    run_cli("ablation", "--config", str(tmp_path / "grid.toml"), "--out", str(coopmerge_dir),
            "--set", "train.steps=1000", "--set", "ablation.seeds=[0]")
    with pytest.raises(ValueError, match="another config"):
        sweep(tmp_path / "grid.toml", coopmerge_dir, quiet=True)


def test_tiny_search_writes_a_config_train_accepts(cluster, tmp_path):
    cfg = tmp_path / "search.toml"
    cfg.write_text(
        """
[search]
trials = 3
concurrent = 2
eval_episodes = 10
seed = 1
[search.space]
"dqn.net.learning_rate" = { log_uniform = [1e-4, 1e-2] }
"dqn.batch_size" = { choice = [16, 32] }
[train]
algo = "ddqn"
steps = 3000
[dqn]
train_start = 500
"""
    )
    result = search(cfg, tmp_path / "search", quiet=True)
    rows = list(csv.DictReader(io.StringIO((tmp_path / "search" / "trials.csv").read_text())))
    assert len(rows) == 3 and result["errors"] == []
    objectives = [float(r["objective"]) for r in rows]
    assert objectives == sorted(objectives)
    for r in rows:
        assert 1e-4 <= float(r["dqn.net.learning_rate"]) <= 1e-2 and r["dqn.batch_size"] in ("16", "32")
        assert float(r["objective"]) == pytest.approx(float(r["collision_pct"]) + float(r["timeout_pct"]))
    best = tomllib.loads((tmp_path / "search" / "best.toml").read_text())
    assert best["dqn"]["batch_size"] == result["best_params"]["dqn.batch_size"]
    assert best["dqn"]["net"]["learning_rate"] == result["best_params"]["dqn.net.learning_rate"]
    assert best["train"] == {"algo": "ddqn", "steps": 3000}
    # The CLI trains from it, and the run is the best trial's: same objective on the same episodes.
    run = tmp_path / "best-run"
    run_cli("train", "--config", str(tmp_path / "search" / "best.toml"), "--out", str(run),
            "--set", "train.final_eval_episodes=0")
    again = coopmerge.evaluate(run / "policy.safetensors", episodes=10, seed=2019)
    assert again["collision_pct"] + again["timeout_pct"] == pytest.approx(result["best"]["objective"])


def test_search_refuses_bad_spaces_by_name(tmp_path):
    base = {"train": {"algo": "ddqn", "steps": 1000}}
    for space, needle in [
        ({"dqn.nope": {"uniform": [0, 1]}}, "nope"),
        ({"dqn.gamma": {"normal": [0, 1]}}, "unknown distribution"),
        ({"dqn.gamma": {"uniform": [1, 0]}}, "low must be below high"),
        ({"dqn.net.learning_rate": {"log_uniform": [0, 1]}}, "positive"),
        ({"gamma": {"uniform": [0, 1]}}, "with its table"),
    ]:
        with pytest.raises(ValueError, match=needle):
            search({**base, "search": {"trials": 1, "space": space}}, tmp_path / "s", quiet=True)
    with pytest.raises(ValueError, match="search.trails"):
        search({**base, "search": {"trails": 1, "space": {"dqn.gamma": {"uniform": [0.9, 0.99]}}}},
               tmp_path / "s", quiet=True)
    assert not (tmp_path / "s").exists()


def test_shipped_search_config_is_valid():
    from conftest import REPO

    settings, base = load_config(REPO / "configs" / "search-pqn.toml")
    check_config(settings, base)
    assert base["train"]["algo"] == "pqn" and settings["objective"] == "failure_pct"
    assert settings["cpus_per_trial"] == base["train"]["threads"]
