"""A Stable-Baselines3 `VecEnv` over the batch engine: SB3's learners step thousands of
merge scenarios in one Rust call, with no Python-side vectorization (no DummyVecEnv of
single envs). It behaves as SB3's DummyVecEnv over `MergeEnv` would: same-step autoreset,
`terminal_observation` and `TimeLimit.truncated` in the ended envs' infos."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from coopmerge._config import scenario_json
from coopmerge._coopmerge import N_ACTIONS, VecEnvCore
from coopmerge.env import FLAGS, observation_space
from gymnasium import spaces

__all__ = ["MergeSB3VecEnv"]


class MergeSB3VecEnv(VecEnv):
    """`num_envs` merge scenarios as an SB3 VecEnv. Arguments as `coopmerge.MergeVectorEnv`'s
    (traffic, belief, obs, config, threads, engine). `seed(s)` seeds env i with s + i at the
    next reset, as SB3's vector envs do. Each info also carries the step's `collision`,
    `goal` and `timeout` flags of the envs whose episode ended."""

    def __init__(
        self,
        num_envs: int,
        traffic: str | None = None,
        belief: str | None = None,
        obs: str | None = None,
        config: Mapping[str, Any] | str | None = None,
        threads: int = 1,
        engine: str = "batch",
    ):
        self._core = VecEnvCore(
            int(num_envs), scenario_json(config), traffic, belief, obs, engine, "same-step", int(threads)
        )
        self.render_mode = None
        super().__init__(int(num_envs), observation_space(self._core), spaces.Discrete(N_ACTIONS))
        self._actions: np.ndarray | None = None
        self._reset_done = False

    def reset(self) -> np.ndarray:
        seeded = np.array([s is not None for s in self._seeds])
        obs = None
        if seeded.any():
            seeds = [0 if s is None else int(s) for s in self._seeds]
            obs = self._core.reset_seeds(seeds, seeded.tolist())
        if (~seeded).any():
            obs = self._core.reset_continue((~seeded).tolist())
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._reset_done = True
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async(actions)")
        if not self._reset_done:
            raise RuntimeError("call reset() before step(): the envs have no episode yet")
        obs, reward, terminated, truncated, collision, goal, timeout, final_obs, ended = self._core.step(
            np.asarray(self._actions).reshape(-1)
        )
        self._actions = None
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(ended):
            info = infos[i]
            info["terminal_observation"] = final_obs[i]
            info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            for key, col in zip(FLAGS, (collision, goal, timeout)):
                info[key] = bool(col[i])
        return obs, reward.astype(np.float32), terminated | truncated, infos

    def close(self) -> None:
        pass

    def _indices(self, indices: VecEnvIndices) -> Iterable[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        if attr_name == "render_mode":
            return [None for _ in self._indices(indices)]
        return [getattr(self, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(f"MergeSB3VecEnv: the envs have no settable attribute {attr_name!r}")

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        raise AttributeError(f"MergeSB3VecEnv: the envs have no method {method_name!r}")

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [self._core.render_rgb(i) for i in range(self.num_envs)]
