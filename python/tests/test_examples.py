"""A tiny-budget run of each example script, end to end: training on the batch engine, the
greedy evaluation, the summary it prints and saves."""

import importlib.util
import json
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def check(result, saved, episodes):
    assert result["episodes"] == episodes
    total = result["collision_pct"] + result["timeout_pct"] + result["success_pct"]
    assert total == pytest.approx(100.0)
    assert json.loads(saved.read_text()) == result


def test_cleanrl_pqn_runs_end_to_end(tmp_path):
    pytest.importorskip("torch")
    out = tmp_path / "pqn.json"
    result = load("cleanrl_pqn").main(
        ["--total-timesteps", "8192", "--num-envs", "64", "--num-steps", "16", "--num-minibatches", "4",
         "--eval-episodes", "40", "--save", str(out)]
    )
    assert result["total_timesteps"] == 8192
    check(result, out, 40)


def test_sb3_dqn_runs_end_to_end(tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "dqn.json"
    result = load("sb3_dqn").main(
        ["--total-timesteps", "2000", "--num-envs", "8", "--learning-starts", "500",
         "--eval-episodes", "40", "--save", str(out)]
    )
    assert result["total_timesteps"] >= 2000
    check(result, out, 40)
