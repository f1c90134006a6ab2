"""Bad input from Python raises a Python exception that keeps the Rust message and names what
was wrong: a ValueError for a bad key or value, an OSError for a file that cannot be read."""

import numpy as np
import pytest

import coopmerge


def test_unknown_scenario_key_is_a_value_error_naming_it():
    with pytest.raises(ValueError, match="unknown field `max_carz`"):
        coopmerge.MergeVectorEnv(4, config={"max_carz": 12})


def test_out_of_range_scenario_value_names_the_key_and_the_range():
    with pytest.raises(ValueError, match=r"config key `max_cars` = 40: must be in \[2, 16\]"):
        coopmerge.MergeEnv(config={"max_cars": 40})


def test_bad_enum_names_list_the_choices():
    with pytest.raises(ValueError, match=r"traffic=\"rush\": unknown variant `rush`, expected `dense` or `mixed`"):
        coopmerge.MergeVectorEnv(2, traffic="rush")
    with pytest.raises(ValueError, match="belief="):
        coopmerge.MergeEnv(belief="magic")
    with pytest.raises(ValueError, match="autoreset_mode="):
        coopmerge.MergeVectorEnv(2, autoreset_mode="sometimes")


def test_actions_out_of_range_or_of_the_wrong_shape_are_refused():
    envs = coopmerge.MergeVectorEnv(3)
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions\[1\] = 7: actions are 0..=6"):
        envs.step(np.array([0, 7, 1]))
    with pytest.raises(ValueError, match="expected 3 actions"):
        envs.step(np.array([0, 1]))
    with pytest.raises(ValueError, match="must be integers"):
        envs.step(np.array([0.5, 1.0, 2.0]))
    # any integer dtype, and lists, are accepted
    envs.step(np.array([0, 1, 2], dtype=np.uint8))
    envs.step([6, 5, 4])
    env = coopmerge.MergeEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action -1"):
        env.step(-1)


def test_stepping_an_ended_env_without_autoreset_says_to_reset():
    env = coopmerge.MergeEnv()
    env.reset(seed=0)
    done = False
    while not done:
        _, _, te, tr, _ = env.step(3)
        done = te or tr
    with pytest.raises(RuntimeError, match="reset"):
        env.step(3)


def test_reset_options_and_seeds_are_checked():
    envs = coopmerge.MergeVectorEnv(3, autoreset_mode="disabled")
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['reset_mask_'\]"):
        envs.reset(options={"reset_mask_": np.ones(3, bool)})
    with pytest.raises(ValueError, match="seeds are integers"):
        envs.reset(seed=-1)
    with pytest.raises(ValueError, match="got 2 seeds for 3 envs"):
        envs.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="reset_mask must be a bool array"):
        envs.reset(options={"reset_mask": np.ones(2, bool)})


def test_missing_config_file_is_an_os_error(tmp_path):
    with pytest.raises(OSError):
        coopmerge.MergeEnv(config=tmp_path / "missing.toml")
    with pytest.raises(OSError, match="missing-run.toml"):
        coopmerge.train(tmp_path / "missing-run.toml", out=tmp_path / "run")


def test_misspelt_run_config_key_is_a_value_error_naming_it(tmp_path):
    with pytest.raises(ValueError, match="stepz"):
        coopmerge.train({"train": {"stepz": 10}}, out=tmp_path / "run")
    with pytest.raises(ValueError, match="unknown variant `dqq`"):
        coopmerge.train(algo="dqq", out=tmp_path / "run")
    with pytest.raises(ValueError, match="unknown field `episodez`"):
        coopmerge.evaluate("keep", planner={"episodez": 1})


def test_stepping_before_reset_says_to_reset():
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        coopmerge.MergeVectorEnv(2).step([3, 3])
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        coopmerge.MergeEnv().step(3)
