"""The merge-v0 scenario (spec 2-8) as Gymnasium environments over the Rust engines.

- `MergeEnv`: one scenario, a `gymnasium.Env` (`gymnasium.make("coopmerge/Merge-v0")`), on the
  scalar reference engine.
- `MergeVectorEnv`: `num_envs` scenarios stepped together by the SIMD batch engine, a
  `gymnasium.vector.VectorEnv` (`gymnasium.make_vec("coopmerge/Merge-v0", num_envs=N)`), with
  Gymnasium's three autoreset modes.

Both engines give the same bits, so env i of `MergeVectorEnv(N).reset(seed=s)` runs exactly as
`MergeEnv().reset(seed=s + i)` does, as Gymnasium's `SyncVectorEnv` over `MergeEnv` would
(tests/test_vector_matches_sync.py). Actions are `Discrete(7)`: index k is the spec's action
k + 1, named in `coopmerge.ACTION_NAMES` (hard brake, jerk -1, -0.5, keep, +0.5, +1, release).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from coopmerge._config import scenario_json
from coopmerge._coopmerge import N_ACTIONS, VecEnvCore

__all__ = ["MergeEnv", "MergeVectorEnv", "observation_space"]

_AUTORESET = {
    AutoresetMode.NEXT_STEP: "next-step",
    AutoresetMode.SAME_STEP: "same-step",
    AutoresetMode.DISABLED: "disabled",
}
# Reset options this package reads; any other key is refused by name.
_RESET_OPTIONS = {"reset_mask", "seeding"}
_MAX_SEED = 2**64 - 1
# The info flags of a step (the single env's info keys).
FLAGS = ("collision", "goal", "timeout")


def observation_space(core: VecEnvCore) -> spaces.Box:
    """The 15-value observation (spec 6.2, normalised) as a Box whose bounds hold every value
    the scenario can produce:

    - ego distance to the merge point / 100 m: the ramp is 50 m, the main lane ends 50 m after
      the merge point: [-0.5, 0.5];
    - ego speed / 15 m/s: at most sqrt(v0^2 + 2 * 3.5 m/s^2 * 100 m) (the whole route at the
      largest acceleration) plus one step of it;
    - ego acceleration / -4 m/s^2: the clamp [-4, 3.5] m/s^2 gives [-0.875, 1];
    - neighbour distances / 100 m: |d| <= 150 m on the 150 m road, absent -0.03: [-2, 2];
    - neighbour speeds / 15 m/s: absent -0.2; a C-IDM driver never exceeds the larger of its
      desired speed and its initial speed (mean + 10 standard deviations);
    - cooperation slots (true levels, beliefs or 0): [0, 1].

    The bounds are Rust's (`ObsBounds`), the ones `coopmerge soak` checks every step against.
    """
    low, high = core.obs_bounds
    low = np.asarray(low, dtype=np.float32)
    high = np.asarray(high, dtype=np.float32)
    return spaces.Box(low=low, high=high, dtype=np.float32)


def _autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    """An AutoresetMode, or its name in any spelling: "NextStep", "next-step", "next_step"."""
    if isinstance(mode, AutoresetMode):
        return mode
    key = str(mode).replace("-", "").replace("_", "").lower()
    for m in AutoresetMode:
        if m.value.lower() == key:
            return m
    raise ValueError(
        f"autoreset_mode={mode!r}: one of {[m.value for m in AutoresetMode]} "
        "(or gymnasium.vector.AutoresetMode)"
    )


def _seed_list(seed: int | Sequence[int | None] | None, n: int) -> list[int | None]:
    """Gymnasium's vector seeding: an int s seeds env i with s + i; a list gives each env its
    own seed (None: continue its stream)."""
    if seed is None:
        return [None] * n
    if isinstance(seed, (int, np.integer)):
        seeds: list[int | None] = [int(seed) + i for i in range(n)]
    else:
        seeds = list(seed)
        if len(seeds) != n:
            raise ValueError(f"seed: got {len(seeds)} seeds for {n} envs")
    for i, s in enumerate(seeds):
        if s is not None and not (0 <= int(s) <= _MAX_SEED):
            raise ValueError(f"seed of env {i} is {s}: seeds are integers in [0, 2**64)")
    return seeds


def _check_options(options: Mapping[str, Any] | None) -> dict[str, Any]:
    options = dict(options or {})
    unknown = set(options) - _RESET_OPTIONS
    if unknown:
        raise ValueError(
            f"unknown reset option(s) {sorted(unknown)}; coopmerge reads {sorted(_RESET_OPTIONS)}"
        )
    return options


class MergeVectorEnv(VectorEnv):
    """`num_envs` merge scenarios on the batch engine, a Gymnasium 1.x vector env.

    Args:
        num_envs: scenarios stepped together.
        traffic: "dense" (10-14 cars, the default) or "mixed" (5-12).
        belief: None, or the belief filter in the observation: "probability" (the paper's
            belief RL), "reference" (the reference code's encoding) or "grid".
        obs: "plain", "fo" (the true cooperation levels, RL (FO)) or "belief"; as the CLI's
            --obs (None: as the config says).
        config: the scenario's keys as a dict, or a TOML file of them (spec defaults for the
            rest; unknown keys raise ValueError); traffic, belief and obs apply after it.
        threads: worker threads of a step (results never depend on it).
        autoreset_mode: Gymnasium's AutoresetMode (or its name): next-step (default),
            same-step or disabled.
        engine: "batch" (SIMD) or "scalar" (the f64 reference); the same bits either way.
        render_mode: None or "rgb_array" (the top-down frame of each env).

    Seeding: `reset(seed=s)` seeds env i as `MergeEnv().reset(seed=s + i)`; a list seeds each
    env; `options={"seeding": "vecenv"}` with an int seed resets as the Rust `VecEnv::reset(s)`
    does (env i takes stream (s, i), as `coopmerge train` does). Unseeded envs start from seed
    0's streams: the same bits on every run, as everywhere in coopmerge.

    `infos` holds `collision`, `goal` and `timeout` (bool arrays, each with its `_key` mask)
    in Gymnasium's layout: an env reset in this step (next-step) has no entry; with same-step,
    an ended env's flags are in `final_info` and its last observation in `final_obs`.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        num_envs: int,
        traffic: str | None = None,
        belief: str | None = None,
        obs: str | None = None,
        config: Mapping[str, Any] | str | None = None,
        threads: int = 1,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        engine: str = "batch",
        render_mode: str | None = None,
    ):
        if not isinstance(num_envs, (int, np.integer)) or isinstance(num_envs, bool):
            raise TypeError(f"num_envs must be an int, not {type(num_envs).__name__}")
        if not isinstance(threads, (int, np.integer)) or isinstance(threads, bool) or threads < 1:
            raise ValueError(f"threads must be an int >= 1, got {threads!r}")
        mode = _autoreset_mode(autoreset_mode)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}: None or 'rgb_array'")
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self._core = VecEnvCore(
            int(num_envs),
            scenario_json(config),
            traffic,
            belief,
            obs,
            engine,
            _AUTORESET[mode],
            int(threads),
        )
        self.num_envs = int(num_envs)
        self.render_mode = render_mode
        self.metadata = dict(type(self).metadata, autoreset_mode=mode)
        self.single_observation_space = observation_space(self._core)
        self.single_action_space = spaces.Discrete(N_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._mode = mode
        self._autoreset_envs = np.zeros(self.num_envs, dtype=np.bool_)
        self._all = np.ones(self.num_envs, dtype=np.bool_)
        self._reset_done = False

    # -- properties ------------------------------------------------------------------------

    @property
    def config_toml(self) -> str:
        """The resolved scenario config as TOML (what `coopmerge ... --config` reads)."""
        return self._core.config_toml

    @property
    def obs_names(self) -> list[str]:
        return self._core.obs_names

    @property
    def env_steps(self) -> int:
        """Env steps taken (a vector step of N envs counts N)."""
        return self._core.env_steps

    # -- the Gymnasium API -----------------------------------------------------------------

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        options = _check_options(options)
        seeding = options.get("seeding", "gymnasium")
        if seeding not in ("gymnasium", "vecenv"):
            raise ValueError(f"reset option seeding={seeding!r}: 'gymnasium' or 'vecenv'")
        seeds = _seed_list(seed, self.num_envs)
        if isinstance(seed, (int, np.integer)):
            super().reset(seed=int(seed))
        mask = options.get("reset_mask")
        if mask is not None:
            mask = np.asarray(mask)
            if mask.dtype != np.bool_ or mask.shape != (self.num_envs,):
                raise ValueError(
                    f"reset_mask must be a bool array of shape ({self.num_envs},), "
                    f"got {mask.dtype} {mask.shape}"
                )
            if not mask.any():
                raise ValueError("reset_mask selects no env")
        if seeding == "vecenv":
            if not isinstance(seed, (int, np.integer)) or mask is not None:
                raise ValueError("seeding='vecenv' takes one int seed and resets every env")
            obs = self._core.reset_vecenv(int(seed))
            self._autoreset_envs[:] = False
            self._reset_done = True
            return obs, {}
        sel = self._all if mask is None else mask
        seeded = np.array([s is not None for s in seeds]) & sel
        unseeded = sel & ~seeded
        obs = None
        if seeded.any():
            obs = self._core.reset_seeds([0 if s is None else int(s) for s in seeds], seeded.tolist())
        if unseeded.any():
            obs = self._core.reset_continue(unseeded.tolist())
        self._autoreset_envs[sel] = False
        self._reset_done = True
        return obs, {}

    def step(self, actions):
        if not self._reset_done:
            raise RuntimeError("call reset() before step(): the envs have no episode yet")
        obs, reward, terminated, truncated, collision, goal, timeout, final_obs, has_final = (
            self._core.step(actions)
        )
        infos: dict[str, Any] = {}
        if self._mode is AutoresetMode.NEXT_STEP:
            # An env reset in this step reports the reset's info, which is empty.
            present = ~self._autoreset_envs
            if present.any():
                for key, col in zip(FLAGS, (collision, goal, timeout)):
                    infos[key] = col
                    infos["_" + key] = present.copy()
        elif self._mode is AutoresetMode.SAME_STEP:
            ended = has_final
            present = ~ended
            if present.any():
                # An ended env's step flags moved into final_info; the reset's info is empty.
                for key in FLAGS:
                    infos[key] = np.zeros(self.num_envs, dtype=np.bool_)
                    infos["_" + key] = present.copy()
            if ended.any():
                idx = np.flatnonzero(ended)
                fo = np.full(self.num_envs, None, dtype=object)
                for i in idx:
                    fo[i] = final_obs[i]
                final_info: dict[str, Any] = {}
                for key, col in zip(FLAGS, (collision, goal, timeout)):
                    final_info[key] = np.where(ended, col, False)
                    final_info["_" + key] = ended.copy()
                infos["final_obs"] = fo
                infos["_final_obs"] = ended.copy()
                infos["final_info"] = final_info
                infos["_final_info"] = ended.copy()
        else:
            for key, col in zip(FLAGS, (collision, goal, timeout)):
                infos[key] = col
                infos["_" + key] = self._all.copy()
        self._autoreset_envs = terminated | truncated
        return obs, reward, terminated, truncated, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Every env's top-down frame (`render_mode="rgb_array"`), as SyncVectorEnv gives."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        return tuple(self._core.render_rgb(i) for i in range(self.num_envs))

    def belief(self, i: int) -> list[float] | None:
        """Env i's estimated cooperation level of each main-lane car (None without a belief)."""
        return self._core.belief(int(i))

    def close_extras(self, **kwargs: Any) -> None:
        self._core = None


class MergeEnv(gym.Env):
    """One merge scenario (spec 2-8) on the scalar reference engine, a `gymnasium.Env`.

    The arguments are MergeVectorEnv's (traffic, belief, obs, config, render_mode). An episode
    ends terminated on a collision or at the goal, truncated at the config's time limit (100
    steps of 0.5 s); `info` holds the step's `collision`, `goal` and `timeout` flags (a reset's
    info is empty). `reset(seed=s)` starts the episode env 0 of the Rust `VecEnv` starts after
    `reset(s)`, which `coopmerge rollout --episode-seed s` prints.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        traffic: str | None = None,
        belief: str | None = None,
        obs: str | None = None,
        config: Mapping[str, Any] | str | None = None,
        render_mode: str | None = None,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}: None or 'rgb_array'")
        self._core = VecEnvCore(
            1, scenario_json(config), traffic, belief, obs, "scalar", "disabled", 1
        )
        self.render_mode = render_mode
        self.observation_space = observation_space(self._core)
        self.action_space = spaces.Discrete(N_ACTIONS)
        self._reset_done = False

    @property
    def config_toml(self) -> str:
        return self._core.config_toml

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        options = _check_options(options)
        if set(options) & {"reset_mask", "seeding"}:
            raise ValueError("reset_mask and seeding are options of MergeVectorEnv")
        if seed is not None:
            _seed_list([seed], 1)
        super().reset(seed=seed)
        if seed is None:
            obs = self._core.reset_continue()
        else:
            obs = self._core.reset_seeds([int(seed)])
        self._reset_done = True
        return obs[0], {}

    def step(self, action):
        if not self._reset_done:
            raise RuntimeError("call reset() before step(): the env has no episode yet")
        obs, reward, terminated, truncated, collision, goal, timeout = self._core.step_one(
            int(action)
        )
        return obs, reward, terminated, truncated, {"collision": collision, "goal": goal, "timeout": timeout}

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        return self._core.render_rgb(0)

    def belief(self) -> list[float] | None:
        """The estimated cooperation level of each main-lane car (None without a belief)."""
        return self._core.belief(0)
