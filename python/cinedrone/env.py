"""The Gymnasium environment: one cinedrone episode, 6 s a step, on the Rust simulator.

Observation (SPEC "State", exactly the DQN's input): ``{"map": float32 (24, 24) in [0, 1]
(grey level / 255, 0.2 m a level, row 0 farthest ahead), "shot": int8 one-hot (4,),
"count": float32 (1,) the repetition count over the episode length, "motion": float32 (9,) in
[-4, 4], how the drone and the actor move in the crop's frame (not in the paper's state; the
entries are those of the Rust ``Observation::motion``: the drone's offset forward, left, up over
the shot distance, its velocity forward, left over its max speed, the actor's velocity forward,
left over its walking speed, and the sine and cosine of the camera's azimuth about the actor
relative to the actor's heading)}``. Action: ``Discrete(4)``
in SPEC's shot order, 0 back, 1 front, 2 left, 3 right. Reward: the step's reward of SPEC
(Eq. 4-5). ``terminated`` on a collision, ``truncated`` at the episode's last step.

Rendering: ``render_mode="rgb_array"`` gives the camera's frame now, and
``metadata["render_fps"]`` is one frame per 6 s step, so ``gymnasium.wrappers.RecordVideo``
(which captures one frame a step) plays in real time; ``"rgb_array_list"`` gives every frame
flown since the last ``render()``, ``render_fps`` of them per simulated second (default the
camera's 10), the smooth real-time clip of the episode.

Envs pickle and deep-copy (the copy replays the seed and actions since the last reset, bit
for bit), so ``AsyncVectorEnv(context="spawn")`` and Ray actors can carry them; two threads
sharing one env take turns (each call holds the env's lock).
"""

from __future__ import annotations

import json
import os
from typing import Any, Callable, Optional

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ._cinedrone import Sim, builtin_worlds

#: Shot names by action index.
SHOTS = ("back", "front", "left", "right")

CROP = 24

#: Entries of the observation's "motion".
MOTION = 9


def observation_space() -> spaces.Dict:
    return spaces.Dict(
        {
            "map": spaces.Box(0.0, 1.0, (CROP, CROP), np.float32),
            "shot": spaces.MultiBinary(4),
            "count": spaces.Box(0.0, 1.0, (1,), np.float32),
            "motion": spaces.Box(-4.0, 4.0, (MOTION,), np.float32),
        }
    )


def to_obs(raw) -> dict:
    """(map bytes, shot index, count, motion) from the Rust core -> the observation dict."""
    map_bytes, shot, count, motion = raw
    one_hot = np.zeros(4, dtype=np.int8)
    one_hot[shot] = 1
    return {
        "map": np.frombuffer(map_bytes, dtype="<f4").reshape(CROP, CROP).astype(np.float32),
        "shot": one_hot,
        "count": np.array([count], dtype=np.float32),
        "motion": np.array(motion, dtype=np.float32),
    }


def _check_action(action) -> int:
    # Accept Python and NumPy integers (what spaces.Discrete samples), refuse the rest with
    # the CLI's wording instead of letting a float or a string reach the simulator.
    if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
        if isinstance(action, np.ndarray) and action.shape == () and np.issubdtype(action.dtype, np.integer):
            return int(action)
        raise TypeError(f"action: must be an integer 0-3 (0 back, 1 front, 2 left, 3 right), got {type(action).__name__}")
    return int(action)


_BUILTIN: Optional[dict] = None


def builtin_routes() -> dict:
    """{world: [routes]} of the built-in worlds."""
    global _BUILTIN
    if _BUILTIN is None:
        _BUILTIN = dict(builtin_worlds())
    return _BUILTIN


def resolve_name(world: Any, route: Optional[str]) -> tuple:
    """(world, route) of ``world`` given alone as an id: a world name or file first
    (``blockworld-train`` is a world), else ``WORLD-ROUTE`` split at the last dash
    (``neighborhood-train`` is world ``neighborhood``, route ``train``); a Gymnasium id
    ``[cinedrone:]cinedrone/WORLD-ROUTE-v0`` too."""
    if isinstance(world, os.PathLike):
        return os.fspath(world), route
    if route is not None or not isinstance(world, str):
        return world, route
    name = world
    for prefix in ("cinedrone:", "cinedrone/"):
        if name.startswith(prefix):
            name = name[len(prefix):]
    if name != world and name.endswith("-v0"):
        name = name[: -len("-v0")]
    routes = builtin_routes()
    if name in routes or os.path.exists(name):
        return name, None
    w, _, r = name.rpartition("-")
    if w in routes and r in routes[w]:
        return w, r
    return world, route


def check_render_fps(render_fps: Optional[float], camera_fps: float) -> float:
    """The frame rate of ``rgb_array_list`` rendering: the camera's, or a divisor of it."""
    if render_fps is None:
        return camera_fps
    if isinstance(render_fps, bool) or not isinstance(render_fps, (int, float, np.integer, np.floating)):
        raise TypeError(f"render_fps: must be a number, got {type(render_fps).__name__}")
    stride = camera_fps / float(render_fps)
    if not (render_fps > 0 and abs(stride - round(stride)) < 1e-9 and round(stride) >= 1):
        raise ValueError(f"render_fps: must divide the camera's {camera_fps:g} frames per second (e.g. {camera_fps:g}, {camera_fps / 2:g}, 1), got {render_fps}")
    return float(render_fps)


class CinedroneEnv(gym.Env):
    """One cinedrone environment on ``world`` (a built-in name, a ``NAME.world.toml`` file,
    or ``WORLD-ROUTE`` as in the Gymnasium ids) and ``route`` (default: the world's first
    route; ``roam`` for the roaming actor). ``config`` is a TOML file path or a dict of its
    tables, read as ``--config`` is. ``render_fps`` sets the frames per simulated second of
    ``rgb_array_list`` rendering (default the camera's 10; it must divide it)."""

    metadata = {"render_modes": ["rgb_array", "rgb_array_list"], "render_fps": 10}

    def __init__(self, world: str, route: Optional[str] = None, config: Any = None, render_mode: Optional[str] = None, render_fps: Optional[float] = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: must be None, 'rgb_array' or 'rgb_array_list', got {render_mode!r}")
        if isinstance(config, os.PathLike):
            config = os.fspath(config)
        world, route = resolve_name(world, route)
        self._sim = Sim(world, route, config)
        self.render_mode = render_mode
        self.observation_space = observation_space()
        self.action_space = spaces.Discrete(4)
        width, height = self._sim.frame_size
        self._frame_shape = (height, width, 3)
        self.spec_world = self._sim.world
        self.spec_route = self._sim.route
        camera_fps = self._sim.frames_per_step / self.step_seconds
        fps = check_render_fps(render_fps, camera_fps)
        self._stride = int(round(camera_fps / fps))
        # Per instance, the rate that plays the frames in real time: RecordVideo captures one
        # `rgb_array` frame per step (one per 6 s), a list holds `fps` frames a second.
        self.metadata = dict(type(self).metadata, render_fps=fps if render_mode == "rgb_array_list" else 1.0 / self.step_seconds)
        self._frames: list = []

    @property
    def step_seconds(self) -> float:
        """Simulated seconds per decision step."""
        return self._sim.step_seconds

    @property
    def steps_per_episode(self) -> int:
        return self._sim.steps_per_episode

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise TypeError(f"seed: must be an integer or None, got {type(seed).__name__}")
        super().reset(seed=None if seed is None else int(seed))
        if seed is None:
            # Unseeded resets draw the episode seed from the env's generator (seeded by the
            # last seeded reset), so a run stays reproducible.
            seed = int(self.np_random.integers(0, 2**63 - 1))
        if seed < 0:
            raise ValueError(f"seed: must be non-negative, got {seed}")
        obs = to_obs(self._sim.reset(int(seed)))
        if self.render_mode == "rgb_array_list":
            self._frames = [self._frame(b) for b in self._sim.render_step(self._stride)]
        return obs, {"seed": int(seed)}

    def step(self, action):
        raw, reward, terminated, truncated, info = self._sim.step(_check_action(action))
        if self.render_mode == "rgb_array_list":
            self._frames.extend(self._frame(b) for b in self._sim.render_step(self._stride))
        return to_obs(raw), float(reward), bool(terminated), bool(truncated), json.loads(info)

    def _frame(self, rgb: bytes) -> np.ndarray:
        return np.frombuffer(rgb, dtype=np.uint8).reshape(self._frame_shape).copy()

    def render(self):
        """``rgb_array``: the camera's frame now (height x width x 3, uint8).
        ``rgb_array_list``: the frames flown since the last call (the reset's first frame,
        then ``render_fps`` per simulated second), as Gymnasium's render collection does."""
        if self.render_mode == "rgb_array":
            return self._frame(self._sim.render())
        if self.render_mode == "rgb_array_list":
            frames, self._frames = self._frames, []
            return frames
        return None

    def close(self):
        """Frees the simulator; a later ``reset`` or ``step`` raises CinedroneError."""
        self._sim.close()
        self._frames = []
        super().close()


def make(world: str, route: Optional[str] = None, config: Any = None, render_mode: Optional[str] = None, render_fps: Optional[float] = None) -> CinedroneEnv:
    """A :class:`CinedroneEnv` (with Gymnasium's order-enforcing and checking wrappers left to
    ``gymnasium.make``). ``world`` may be ``WORLD-ROUTE`` or a Gymnasium id when ``route`` is
    not given: ``make("neighborhood-train")`` is ``make("neighborhood", "train")``."""
    return CinedroneEnv(world, route, config=config, render_mode=render_mode, render_fps=render_fps)


Policy = Callable[[dict], int]
