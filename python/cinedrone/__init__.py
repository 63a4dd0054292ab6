"""cinedrone: autonomous aerial cinematography on cinedrone's Rust simulator.

A Gymnasium environment whose every step is the Rust simulator's (the same code the
``cinedrone`` command runs), a vectorised environment stepped on Rust threads, and training
and evaluation calling the Rust DQN and evaluator.

    import cinedrone
    env = cinedrone.make("blockworld-train", "path")
    obs, info = env.reset(seed=3)          # episode 0 of `cinedrone eval --seed 3`
    obs, reward, terminated, truncated, info = env.step(1)   # 0 back, 1 front, 2 left, 3 right

The built-in worlds are registered with Gymnasium as ``cinedrone/WORLD-ROUTE-v0`` (see
:data:`ENV_IDS`), with :class:`VectorEnv` as their vector entry point. A name is first a
world, then ``WORLD-ROUTE`` split at the last dash: ``blockworld-train`` is a world (route
``path``), ``neighborhood-train`` is world ``neighborhood``, route ``train``. In a fresh
interpreter that has not imported cinedrone (a spawned worker), write the id
``"cinedrone:cinedrone/WORLD-ROUTE-v0"`` so Gymnasium imports the package first; an env
object (picklable) or ``gymnasium.make_vec`` needs nothing.
"""

from ._cinedrone import CinedroneError, __version__, builtin_worlds, run_cli
from .env import SHOTS, CinedroneEnv, builtin_routes, make
from .vector import VectorEnv
from .train import evaluate, train

#: (world, [routes]) of every built-in world, as `cinedrone worlds` lists them.
BUILTIN_ROUTES = list(builtin_routes().items())

#: Gymnasium ids of the built-in worlds: ``cinedrone/WORLD-ROUTE-v0``.
ENV_IDS = [f"cinedrone/{w}-{r}-v0" for w, routes in BUILTIN_ROUTES for r in routes]


def _register():
    import gymnasium

    for w, routes in BUILTIN_ROUTES:
        for r in routes:
            env_id = f"cinedrone/{w}-{r}-v0"
            if env_id not in gymnasium.registry:
                gymnasium.register(id=env_id, entry_point="cinedrone.env:CinedroneEnv", vector_entry_point="cinedrone.vector:VectorEnv", kwargs={"world": w, "route": r})


_register()

__all__ = [
    "BUILTIN_ROUTES",
    "ENV_IDS",
    "SHOTS",
    "CinedroneEnv",
    "CinedroneError",
    "VectorEnv",
    "builtin_worlds",
    "evaluate",
    "make",
    "run_cli",
    "train",
    "__version__",
]
