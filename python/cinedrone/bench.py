"""Environment steps per second from Python (one env; VectorEnv and Gymnasium's
SyncVectorEnv of n envs) against the Rust simulator alone (`cinedrone bench sim`, one thread)
in the same run: the binding's overhead and what stepping on threads gains.

    python -m cinedrone.bench [--episodes 40] [--cli target/release/cinedrone]
"""

import argparse
import os
import re
import shutil
import subprocess
import time

import numpy as np

import cinedrone


def python_steps_per_s(n_envs: int, episodes: int, world: str, route: str, kind: str = "vector") -> float:
    rng = np.random.default_rng(7)
    if n_envs == 1 and kind == "vector":
        env = cinedrone.make(world, route)
        steps, t = 0, time.perf_counter()
        for i in range(episodes):
            env.reset(seed=i)
            while True:
                _, _, term, trunc, _ = env.step(int(rng.integers(4)))
                steps += 1
                if term or trunc:
                    break
        return steps / (time.perf_counter() - t)
    if kind == "vector":
        venv = cinedrone.VectorEnv(n_envs, world, route)
    else:
        import gymnasium

        venv = gymnasium.vector.SyncVectorEnv([lambda: cinedrone.make(world, route) for _ in range(n_envs)])
    venv.reset(seed=0)
    steps, t = 0, time.perf_counter()
    # The same number of decision steps in all (autoreset steps count: they reset an env).
    for _ in range(episodes * 5 // n_envs):
        venv.step(rng.integers(0, 4, size=n_envs))
        steps += n_envs
    return steps / (time.perf_counter() - t)


def rust_steps_per_s(cli: str, episodes: int) -> float:
    out = subprocess.run([cli, "bench", "sim", "--planner", "chomp", "--episodes", str(episodes)], check=True, capture_output=True, text=True).stdout
    row = next(line for line in out.splitlines() if line.startswith("blockworld-train"))
    rtf = float(row.split()[-1])
    return rtf / 6.0  # 6 s of simulated time per decision step


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=40)
    p.add_argument("--cli", default=None, help="the cinedrone binary (default: target/release/cinedrone or PATH)")
    a = p.parse_args()
    cli = a.cli or next((c for c in [os.path.join(os.environ.get("CARGO_TARGET_DIR", "target"), "release", "cinedrone"), shutil.which("cinedrone")] if c and os.path.exists(c)), None)
    world, route = "blockworld-train", "path"
    print(f"steps per second, {world} / {route}, CHOMP, random actions, {a.episodes} episodes, {os.cpu_count()} cores")
    rust = rust_steps_per_s(cli, a.episodes) if cli else None
    if rust:
        print(f"{'rust bench sim (1 thread)':<28} {rust:>9.1f}")
    else:
        print(f"{'rust bench sim (1 thread)':<28} {'skipped':>9}  (no cinedrone binary: build it with `cargo build --release` or pass --cli PATH)")
    one = None
    for label, n, kind in [("python env", 1, "vector"), ("python VectorEnv(2)", 2, "vector"), ("python SyncVectorEnv(2)", 2, "sync"), ("python VectorEnv(4)", 4, "vector")]:
        sps = python_steps_per_s(n, a.episodes, world, route, kind)
        one = one or sps
        ratio = f"  {sps / rust:.2f}x of rust" if rust else ""
        print(f"{label:<28} {sps:>9.1f}  {sps / one:.2f}x one env{ratio}")


if __name__ == "__main__":
    main()
