"""coopmerge.train / evaluate / reproduce call the library functions the CLI calls and return
what the CLI prints, as dicts."""

import json
import os
from pathlib import Path

import pytest

import coopmerge
from conftest import run_cli


def test_evaluate_returns_what_coopmerge_eval_prints():
    ours = coopmerge.evaluate("random", episodes=40, seed=3, threads=2, traffic="mixed")
    cli = json.loads(run_cli("eval", "--policy", "random", "--episodes", "40", "--seed", "3", "--traffic", "mixed", "--json"))
    assert ours == cli
    assert ours["episodes"] == 40 and ours["min_cars"] == 5


def test_the_planners_beyond_the_paper_and_the_shield_evaluate_as_the_cli_does():
    net = str(Path(__file__).resolve().parents[2] / "assets/reference/policy_false.safetensors")
    planner = {"iterations": 10, "depth": 8, "guide": net}
    ours = coopmerge.evaluate("mcts-guided", episodes=4, seed=1, planner=planner)
    cli = json.loads(run_cli("eval", "--policy", "mcts-guided", "--guide", net, "--iterations", "10",
                             "--depth", "8", "--episodes", "4", "--seed", "1", "--json"))
    assert ours == cli
    shielded = coopmerge.evaluate(net, episodes=6, seed=2, shield={"kind": "worst-case", "horizon": 3})
    cli = json.loads(run_cli("eval", "--policy", net, "--episodes", "6", "--seed", "2", "--shield",
                             "--shield-kind", "worst-case", "--shield-horizon", "3", "--json"))
    assert shielded == cli
    assert shielded["shield"]["kind"] == "worst-case" and "shield_replaced_pct" in shielded
    with pytest.raises(ValueError, match="shield.horizon"):
        coopmerge.evaluate(net, episodes=1, shield={"horizon": 0})


def test_train_runs_a_tiny_pqn_and_its_policy_evaluates(tmp_path):
    out = tmp_path / "run"
    report = coopmerge.train(
        {"train": {"algo": "pqn", "steps": 20_000, "envs": 64, "final_eval_episodes": 20}},
        out=out,
        seed=3,
    )
    assert report["algo"] == "pqn" and report["env_steps"] >= 20_000
    assert (out / "policy.safetensors").is_file() and (out / "eval.json").is_file()
    # the run's final evaluation is `evaluate` of its policy on the same episodes
    again = coopmerge.evaluate(out / "policy.safetensors", episodes=20, seed=report["eval_seed"])
    for key in ("collision_pct", "timeout_pct", "success_pct", "avg_steps", "avg_return"):
        assert again[key] == report["eval"][key], key
    # the same config again is the same run: the same policy bits
    out2 = tmp_path / "run2"
    coopmerge.train({"train": {"algo": "pqn", "steps": 20_000, "envs": 64, "final_eval_episodes": 20}}, out=out2, seed=3)
    assert (out / "policy.safetensors").read_bytes() == (out2 / "policy.safetensors").read_bytes()


def test_train_from_a_config_file_with_overrides(tmp_path):
    repo = os.path.join(os.path.dirname(__file__), "..", "..")
    report = coopmerge.train(
        os.path.join(repo, "configs", "pqn.toml"),
        out=tmp_path / "run",
        steps=10_000,
        envs=32,
        final_eval_episodes=10,
        **{"train.curriculum": []},
    )
    assert report["algo"] == "pqn"


def test_reproduce_writes_the_table(tmp_path):
    summary = coopmerge.reproduce(
        tmp_path / "rep",
        quick=True,
        **{"quick.steps": 10_000, "quick.eval_episodes": 10, "reproduce.policies": ["rl"], "reproduce.gif": False, "reproduce.seeds": 1},
    )
    assert (tmp_path / "rep" / "results.csv").is_file()
    (row,) = summary["rows"]
    assert (row["policy"], row["label"], row["episodes"], row["eval_seed"]) == ("rl", "RL", 10, 2019)
    assert row["collision_pct"] + row["timeout_pct"] <= 100.0
    assert summary["table"].splitlines()[2].startswith("| RL |")
    assert summary["table"] in (tmp_path / "rep" / "results.md").read_text()
