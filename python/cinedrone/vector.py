"""``VectorEnv``: n cinedrone environments stepped together in Rust, on threads with the GIL
released, following Gymnasium's vector API (batched arrays, next-step autoreset)."""

from __future__ import annotations

import json
import os
from typing import Any, Optional, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector.utils import batch_space

from ._cinedrone import VecSim
from .env import CROP, _check_action, observation_space


class VectorEnv(gym.vector.VectorEnv):
    """``VectorEnv(n, world, route=None, config=None)``. After an episode ends in env i, the
    next ``step`` resets env i (its action is ignored) and reports reward 0, as Gymnasium's
    ``AutoresetMode.NEXT_STEP``."""

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP}

    def __init__(self, n: int, world: str, route: Optional[str] = None, config: Any = None):
        if isinstance(config, os.PathLike):
            config = os.fspath(config)
        self._sim = VecSim(int(n), os.fspath(world) if isinstance(world, os.PathLike) else world, route, config)
        self.num_envs = int(n)
        self.single_observation_space = observation_space()
        self.single_action_space = spaces.Discrete(4)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)
        self._rng = np.random.default_rng()

    def _batch(self, raw):
        maps, shots, counts = raw
        n = self.num_envs
        one_hot = np.zeros((n, 4), dtype=np.int8)
        one_hot[np.arange(n), np.asarray(shots)] = 1
        return {
            "map": np.frombuffer(maps, dtype="<f4").reshape(n, CROP, CROP).astype(np.float32),
            "shot": one_hot,
            "count": np.asarray(counts, dtype=np.float32).reshape(n, 1),
        }

    def _draw(self) -> int:
        return int(self._rng.integers(0, 2**63 - 1))

    def reset(self, *, seed: Optional[int | Sequence[int]] = None, options: Optional[dict] = None):
        """``seed`` an int gives env i the seed ``seed + i`` (Gymnasium's convention); a list
        gives each its own."""
        if seed is None:
            seeds = [self._draw() for _ in range(self.num_envs)]
        elif isinstance(seed, (int, np.integer)):
            self._rng = np.random.default_rng(int(seed))
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = [int(s) for s in seed]
            self._rng = np.random.default_rng(seeds)
        obs = self._batch(self._sim.reset(seeds))
        self._needs_reset[:] = False
        return obs, {"seed": np.asarray(seeds, dtype=np.int64)}

    def step(self, actions):
        acts = [_check_action(a) for a in np.asarray(actions).reshape(-1).tolist()] if not isinstance(actions, (list, tuple)) else [_check_action(a) for a in actions]
        resets = [self._draw() if r else None for r in self._needs_reset]
        raw, rewards, terminated, truncated, infos = self._sim.step(acts, resets)
        terminated = np.asarray(terminated, dtype=bool)
        truncated = np.asarray(truncated, dtype=bool)
        self._needs_reset = terminated | truncated
        info = {"steps": [None if i is None else json.loads(i) for i in infos]}
        return self._batch(raw), np.asarray(rewards, dtype=np.float64), terminated, truncated, info
