"""Training and evaluation through the Rust code the CLI runs: ``train`` is ``cinedrone
train``, ``evaluate`` is ``cinedrone eval`` (or, for a Python callable of the observation,
the same episodes and the same record)."""

from __future__ import annotations

import json
import os
import tempfile
from typing import Any, Callable, Optional, Union

from ._cinedrone import CinedroneError, config_to_toml, evaluate_callable, evaluate_policies, run_cli
from .env import observation_space, resolve_name, to_obs

PathLike = Union[str, "os.PathLike[str]"]


def _config_file(config: Any, tmp: str) -> Optional[str]:
    """A path for ``--config``: a path as it is, a dict written as TOML by the Rust core
    (checked when the CLI reads it back)."""
    if config is None:
        return None
    if isinstance(config, (str, os.PathLike)):
        return os.fspath(config)
    if isinstance(config, dict):
        path = os.path.join(tmp, "config.toml")
        with open(path, "w") as f:
            f.write(config_to_toml(config))
        return path
    raise CinedroneError(f"config: must be a path to a TOML file or a dict, got {type(config).__name__}")


def train(world: Optional[str], route: Optional[str], out: PathLike, *, episodes: Optional[int] = None, seed: int = 0, config: Any = None, planner: Optional[str] = None, resume: bool = False, reward: Optional[str] = None, preset: Optional[str] = None, assist_budget: Optional[int] = None, query: Optional[str] = None) -> str:
    """Trains the DQN as ``cinedrone train`` does and returns the run directory (model,
    resolved config, metrics.csv, reward curves). ``preset="generalist"`` trains across
    generated worlds (``world`` may then be None). Ctrl-C stops it after the episode in
    flight with its checkpoint saved (``resume=True`` continues it to the same model) and
    raises KeyboardInterrupt. ``reward="model:RM"`` trains from a fitted reward model;
    ``reward="raters", assist_budget=N`` asks the synthetic panel only N steps, where its
    reward model is unsure (``query="random"`` for random steps), as ``--assist --budget N``."""
    with tempfile.TemporaryDirectory() as tmp:
        args = ["train", "--out", os.fspath(out), "--seed", str(int(seed))]
        if world is not None:
            args += ["--world", os.fspath(world)]
        if preset is not None:
            args += ["--preset", preset]
        if route is not None:
            args += ["--route", route]
        if episodes is not None:
            args += ["--episodes", str(int(episodes))]
        cfg = _config_file(config, tmp)
        if cfg is not None:
            args += ["--config", cfg]
        if planner is not None:
            args += ["--planner", planner]
        if reward is not None:
            args += ["--reward", reward]
        if assist_budget is not None:
            args += ["--assist", "--budget", str(int(assist_budget))]
            if query is not None:
                args += ["--query", query]
        elif query is not None:
            raise ValueError("query needs assist_budget")
        if resume:
            args.append("--resume")
        run_cli(args)
    return os.fspath(out)


def evaluate(world: str, route: Optional[str], policy: Union[str, PathLike, Callable[[Any], int]], *, episodes: int = 20, seed: int = 0, config: Any = None, name: Optional[str] = None, flatten: bool = False) -> dict:
    """The evaluation record of ``cinedrone eval`` as a dict, printing nothing. ``policy`` is
    a built-in name (random, back, front, left, right, oracle), a trained run directory or
    model file, ``lookahead[-K]:RUN`` (the run's network searching K guessed futures before
    each decision), or a Python callable ``f(observation) -> action``, scored on the same
    episodes. With ``flatten=True`` the callable gets the observation as learners do, the
    flat float32 vector of ``gymnasium.spaces.flatten`` (the space's keys in sorted order:
    count, map, motion, shot one-hot; 590 values) instead of the dict."""
    world, route = resolve_name(world, route)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = _config_file(config, tmp)
        if callable(policy):
            if flatten:
                space = observation_space()
                wrapped = lambda m, s, c, mo: policy(gym_flatten(space, to_obs((m, s, c, mo))))  # noqa: E731
            else:
                wrapped = lambda m, s, c, mo: policy(to_obs((m, s, c, mo)))  # noqa: E731
            label = name or getattr(policy, "__name__", "python")
            return json.loads(evaluate_callable(os.fspath(world), route, wrapped, label, int(episodes), int(seed), cfg))
        return json.loads(evaluate_policies(os.fspath(world), route, os.fspath(policy), int(episodes), int(seed), cfg))


def gym_flatten(space, obs):
    from gymnasium.spaces import flatten

    return flatten(space, obs).astype("float32")
