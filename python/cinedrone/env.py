"""The Gymnasium environment: one cinedrone episode, 6 s a step, on the Rust simulator.

Observation (SPEC "State", exactly the DQN's input): ``{"map": float32 (24, 24) in [0, 1]
(grey level / 255, 0.2 m a level, row 0 farthest ahead), "shot": int8 one-hot (4,),
"count": float32 (1,) the repetition count over the episode length}``. Action: ``Discrete(4)``
in SPEC's shot order, 0 back, 1 front, 2 left, 3 right. Reward: the step's reward of SPEC
(Eq. 4-5). ``terminated`` on a collision, ``truncated`` at the episode's last step.
"""

from __future__ import annotations

import json
import os
from typing import Any, Callable, Optional

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ._cinedrone import Sim

#: Shot names by action index.
SHOTS = ("back", "front", "left", "right")

CROP = 24


def observation_space() -> spaces.Dict:
    return spaces.Dict(
        {
            "map": spaces.Box(0.0, 1.0, (CROP, CROP), np.float32),
            "shot": spaces.MultiBinary(4),
            "count": spaces.Box(0.0, 1.0, (1,), np.float32),
        }
    )


def to_obs(raw) -> dict:
    """(map bytes, shot index, count) from the Rust core -> the observation dict."""
    map_bytes, shot, count = raw
    one_hot = np.zeros(4, dtype=np.int8)
    one_hot[shot] = 1
    return {
        "map": np.frombuffer(map_bytes, dtype="<f4").reshape(CROP, CROP).astype(np.float32),
        "shot": one_hot,
        "count": np.array([count], dtype=np.float32),
    }


def _check_action(action) -> int:
    # Accept Python and NumPy integers (what spaces.Discrete samples), refuse the rest with
    # the CLI's wording instead of letting a float or a string reach the simulator.
    if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
        if isinstance(action, np.ndarray) and action.shape == () and np.issubdtype(action.dtype, np.integer):
            return int(action)
        raise TypeError(f"action: must be an integer 0-3 (0 back, 1 front, 2 left, 3 right), got {type(action).__name__}")
    return int(action)


class CinedroneEnv(gym.Env):
    """One cinedrone environment on ``world`` (a built-in name or a ``NAME.world.toml``
    file) and ``route`` (default: the world's first route; ``roam`` for the roaming actor).
    ``config`` is a TOML file path or a dict of its tables, read as ``--config`` is."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, world: str, route: Optional[str] = None, config: Any = None, render_mode: Optional[str] = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: must be None or 'rgb_array', got {render_mode!r}")
        if isinstance(config, os.PathLike):
            config = os.fspath(config)
        self._sim = Sim(os.fspath(world) if isinstance(world, os.PathLike) else world, route, config)
        self.render_mode = render_mode
        self.observation_space = observation_space()
        self.action_space = spaces.Discrete(4)
        width, height = self._sim.frame_size
        self._frame_shape = (height, width, 3)
        self.spec_world = self._sim.world
        self.spec_route = self._sim.route

    @property
    def steps_per_episode(self) -> int:
        return self._sim.steps_per_episode

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        if seed is None:
            # Unseeded resets draw the episode seed from the env's generator (seeded by the
            # last seeded reset), so a run stays reproducible.
            seed = int(self.np_random.integers(0, 2**63 - 1))
        if seed < 0:
            raise ValueError(f"seed: must be non-negative, got {seed}")
        obs = to_obs(self._sim.reset(int(seed)))
        return obs, {"seed": int(seed)}

    def step(self, action):
        raw, reward, terminated, truncated, info = self._sim.step(_check_action(action))
        return to_obs(raw), float(reward), bool(terminated), bool(truncated), json.loads(info)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return np.frombuffer(self._sim.render(), dtype=np.uint8).reshape(self._frame_shape).copy()


def make(world: str, route: Optional[str] = None, config: Any = None, render_mode: Optional[str] = None) -> CinedroneEnv:
    """A :class:`CinedroneEnv` (with Gymnasium's order-enforcing and checking wrappers left to
    ``gymnasium.make``)."""
    return CinedroneEnv(world, route, config=config, render_mode=render_mode)


Policy = Callable[[dict], int]
