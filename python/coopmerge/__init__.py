"""coopmerge: cooperation-aware merging in dense traffic (Bouton et al., ITSC 2019) as a
vectorized Rust simulator with the Gymnasium API.

    import gymnasium as gym
    import coopmerge                       # registers coopmerge/Merge-v0

    env = gym.make("coopmerge/Merge-v0")   # one scenario (scalar reference engine)
    envs = coopmerge.MergeVectorEnv(4096, threads=2)   # the SIMD batch engine
    report = coopmerge.train({"train": {"algo": "pqn", "steps": 3_000_000}})

See docs/python.md in the repository.
"""

from coopmerge._cpu import check_cpu as _check_cpu

_check_cpu()

from coopmerge._coopmerge import ACTION_NAMES, N_ACTIONS, OBS_DIM, SCENARIO_ID, build_info, env_stream_seed  # noqa: E402
from coopmerge.api import ablation, evaluate, reproduce, train  # noqa: E402
from coopmerge.env import MergeEnv, MergeVectorEnv, observation_space  # noqa: E402
from coopmerge.registration import ENV_ID, register_envs  # noqa: E402

register_envs()

__version__ = "0.1.0"
__all__ = [
    "ACTION_NAMES",
    "ablation",
    "ENV_ID",
    "MergeEnv",
    "MergeVectorEnv",
    "N_ACTIONS",
    "OBS_DIM",
    "SCENARIO_ID",
    "build_info",
    "env_stream_seed",
    "evaluate",
    "observation_space",
    "register_envs",
    "reproduce",
    "train",
]


def __getattr__(name):
    # The Stable-Baselines3 adapter imports SB3 (and torch) only when asked for.
    if name == "MergeSB3VecEnv":
        from coopmerge.sb3 import MergeSB3VecEnv

        return MergeSB3VecEnv
    raise AttributeError(f"module 'coopmerge' has no attribute {name!r}")
