"""``VectorEnv``: n cinedrone environments stepped together in Rust, on threads with the GIL
released, following Gymnasium's vector API: batched arrays, next-step autoreset, per-key
info arrays with ``_key`` masks, ``reset_mask``, and the seeding of ``SyncVectorEnv`` (each
env has its own generator, seeded by its seeded reset, that draws the seeds of its
unseeded resets and autoresets), so it flies exactly the episodes ``SyncVectorEnv`` of
:class:`~cinedrone.CinedroneEnv` flies with the same seeds."""

from __future__ import annotations

import json
import os
from typing import Any, Optional, Sequence

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector.utils import batch_space

from ._cinedrone import VecSim
from .env import CROP, MOTION, _check_action, observation_space, resolve_name


class VectorEnv(gym.vector.VectorEnv):
    """``VectorEnv(num_envs, world, route=None, config=None, render_mode=None)``. After an
    episode ends in env i, the next ``step`` resets env i (its action is ignored) and reports
    reward 0 and the reset's info, as Gymnasium's ``AutoresetMode.NEXT_STEP``. Registered as
    the ids' ``vector_entry_point``: ``gymnasium.make_vec("cinedrone/blockworld-train-path-v0",
    4)`` builds one."""

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, num_envs: int, world: str, route: Optional[str] = None, config: Any = None, render_mode: Optional[str] = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: must be None or 'rgb_array', got {render_mode!r}")
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
            raise TypeError(f"num_envs: must be an integer, got {type(num_envs).__name__}")
        if isinstance(config, os.PathLike):
            config = os.fspath(config)
        world, route = resolve_name(world, route)
        self._sim = VecSim(int(num_envs), world, route, config)
        self.num_envs = int(num_envs)
        self.render_mode = render_mode
        self.single_observation_space = observation_space()
        self.single_action_space = spaces.Discrete(4)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        # Env i's generator, as CinedroneEnv's np_random: None until its first reset.
        self._np_randoms: list = [None] * self.num_envs

    def _batch(self, raw):
        maps, shots, counts, motions = raw
        n = self.num_envs
        one_hot = np.zeros((n, 4), dtype=np.int8)
        one_hot[np.arange(n), np.asarray(shots)] = 1
        return {
            "map": np.frombuffer(maps, dtype="<f4").reshape(n, CROP, CROP).astype(np.float32),
            "shot": one_hot,
            "count": np.asarray(counts, dtype=np.float32).reshape(n, 1),
            "motion": np.asarray(motions, dtype=np.float32).reshape(n, MOTION),
        }

    def _draw(self, i: int) -> int:
        """The seed of env i's unseeded reset, from its generator (CinedroneEnv.reset's draw)."""
        if self._np_randoms[i] is None:
            self._np_randoms[i], _ = seeding.np_random()
        return int(self._np_randoms[i].integers(0, 2**63 - 1))

    def reset(self, *, seed: Optional[int | Sequence[Optional[int]]] = None, options: Optional[dict] = None):
        """``seed``: None (each env draws its own), an int (env i gets ``seed + i``) or a list
        of ints or Nones. ``options={"reset_mask": mask}`` resets only the envs where the bool
        array ``mask`` is True; the others keep their episodes."""
        n = self.num_envs
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed: a list of seeds must have num_envs={n} entries, got {len(seeds)}")
        for s in seeds:
            if s is not None and (isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0):
                raise ValueError(f"seed: each seed must be a non-negative integer or None, got {s!r}")
        mask = np.ones(n, dtype=bool)
        if options is not None and "reset_mask" in options:
            mask = options["reset_mask"]
            if not isinstance(mask, np.ndarray):
                raise TypeError(f"`options['reset_mask']` must be a numpy array, got {type(mask)}")
            if mask.shape != (n,):
                raise ValueError(f"`options['reset_mask']` must have shape `({n},)`, got {mask.shape}")
            if mask.dtype != np.bool_:
                raise TypeError(f"`options['reset_mask']` must have `dtype=np.bool_`, got {mask.dtype}")
            if not mask.any():
                raise ValueError(f"`options['reset_mask']` must contain a boolean array with at least one True value, got reset_mask={mask}")
        saved = self._save_generators()
        episode_seeds: list = [None] * n
        for i in range(n):
            if not mask[i]:
                continue
            if seeds[i] is not None:
                self._np_randoms[i], _ = seeding.np_random(int(seeds[i]))
                episode_seeds[i] = int(seeds[i])
            else:
                episode_seeds[i] = self._draw(i)
        try:
            obs = self._batch(self._sim.reset(episode_seeds))
        except Exception:
            self._restore_generators(saved)
            raise
        self._autoreset[mask] = False
        infos: dict = {}
        for i in range(n):
            if mask[i]:
                infos = self._add_info(infos, {"seed": episode_seeds[i]}, i)
        return obs, infos

    def _save_generators(self):
        return [None if g is None else g.bit_generator.state for g in self._np_randoms]

    def _restore_generators(self, saved):
        for i, st in enumerate(saved):
            if st is None:
                self._np_randoms[i] = None
            else:
                self._np_randoms[i].bit_generator.state = st

    def step(self, actions):
        """Steps every env (the whole batch is checked before any env moves, so a bad action
        changes nothing). Returns (observations, rewards, terminated, truncated, infos):
        infos has one array per key of the envs' infos and a ``_key`` mask of the envs that
        reported it; an env that autoreset reports its reset's ``seed``."""
        n = self.num_envs
        flat = list(actions) if isinstance(actions, (list, tuple)) else np.asarray(actions).reshape(-1).tolist()
        if len(flat) != n:
            raise ValueError(f"actions: expected {n} actions (one per env), got {len(flat)}")
        acts = [_check_action(a) for a in flat]
        for i, a in enumerate(acts):
            if not self._autoreset[i] and not 0 <= a <= 3:
                raise ValueError(f"env {i}: action: must be 0-3 (0 back, 1 front, 2 left, 3 right), got {a}")
        # Generators move only where an env autoresets: save them only then.
        saved = self._save_generators() if self._autoreset.any() else None
        resets = [self._draw(i) if self._autoreset[i] else None for i in range(n)]
        try:
            raw, rewards, terminated, truncated, texts = self._sim.step(acts, resets)
        except Exception:
            if saved is not None:
                self._restore_generators(saved)
            raise
        terminated = np.asarray(terminated, dtype=bool)
        truncated = np.asarray(truncated, dtype=bool)
        self._autoreset = terminated | truncated
        infos: dict = {}
        for i in range(n):
            info = {"seed": resets[i]} if resets[i] is not None else json.loads(texts[i])
            infos = self._add_info(infos, info, i)
        return self._batch(raw), np.asarray(rewards, dtype=np.float64), terminated, truncated, infos

    def render(self):
        """``rgb_array``: a tuple of every env's camera frame now (as ``SyncVectorEnv``)."""
        if self.render_mode != "rgb_array":
            return None
        width, height = self._sim.frame_size
        return tuple(np.frombuffer(b, dtype=np.uint8).reshape(height, width, 3).copy() for b in self._sim.render())

    def close_extras(self, **kwargs):
        """Frees the simulators; a later ``reset`` or ``step`` raises CinedroneError."""
        self._sim.close()
