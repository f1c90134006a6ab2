"""Gymnasium registration of `coopmerge/Merge-v0`: `gymnasium.make` builds the single env,
`gymnasium.make_vec(..., vectorization_mode="vector_entry_point")` the batch engine."""

import gymnasium as gym

ENV_ID = "coopmerge/Merge-v0"


def register_envs() -> None:
    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="coopmerge.env:MergeEnv",
        vector_entry_point="coopmerge.env:MergeVectorEnv",
        # The env truncates at its config's time limit itself (100 steps by default), so no
        # TimeLimit wrapper is added on top.
        max_episode_steps=None,
    )
