"""Distributed sweeps on Ray: a grid of seeds x gamma x training world, each cell a Ray task
that trains with the Rust DQN (``cinedrone train``) and evaluates the result (``cinedrone
eval``), retried by Ray if its worker dies. Results go to ``OUT/results.csv`` and
``OUT/results.md``.

The same script runs on a laptop and on a cluster:

    cinedrone-sweep --out sweep                          # ray.init(): a local Ray
    cinedrone-sweep --out sweep --address auto           # an existing cluster (`ray start`)
    cinedrone-sweep --out sweep --address ray://head:10001

On a cluster every node needs the package installed (``pip install ./python``) and ``--out``
on a shared file system, since each task writes its run directory there.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import os
import signal
import sys
from typing import Iterable, List, Optional

#: Columns of results.csv, in order.
COLUMNS = ["train_world", "route", "gamma", "seed", "episodes", "eval_world", "eval_seed", "eval_episodes", "mean_reward_per_step", "collision_rate", "tilt_in_bounds_rate", "presence_in_bounds_rate", "run_dir"]


def run_cell(train_world: str, route: Optional[str], gamma: float, seed: int, episodes: int, eval_world: str, eval_seed: int, eval_episodes: int, out: str) -> dict:
    """One grid cell: train, then evaluate on ``eval_world``. Idempotent: a retried cell
    resumes the run directory its killed attempt left (the Rust checkpoint), so a retry
    gives the same model as an uninterrupted run."""
    from . import evaluate, train

    run_dir = os.path.join(out, "runs", f"{os.path.basename(train_world).replace('.world.toml', '')}-{route or 'default'}-g{gamma}-s{seed}")
    resume = os.path.exists(os.path.join(run_dir, "checkpoint.bin"))
    # Fault injection for the tests: the first attempt of a marked cell dies mid-way, after
    # its training started, as a worker killed by the OS would.
    marker = os.environ.get("CINEDRONE_SWEEP_KILL_ONCE")
    if marker and not os.path.exists(marker) and seed == int(os.environ.get("CINEDRONE_SWEEP_KILL_SEED", "-1")):
        train(train_world, route, run_dir, episodes=max(1, episodes // 2), seed=seed, config={"agent": {"gamma": gamma}})
        with open(marker, "w") as f:
            f.write(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    train(train_world, route, run_dir, episodes=episodes, seed=seed, config={"agent": {"gamma": gamma}}, resume=resume)
    rec = evaluate(eval_world, route if eval_world == train_world else None, run_dir, episodes=eval_episodes, seed=eval_seed)
    return {
        "train_world": train_world,
        "route": route or "",
        "gamma": gamma,
        "seed": seed,
        "episodes": episodes,
        "eval_world": eval_world,
        "eval_seed": eval_seed,
        "eval_episodes": eval_episodes,
        "mean_reward_per_step": rec["mean_reward_per_step"],
        "collision_rate": rec["collision_rate"],
        "tilt_in_bounds_rate": rec["tilt_in_bounds_rate"],
        "presence_in_bounds_rate": rec["presence_in_bounds_rate"],
        "run_dir": run_dir,
    }


class RayMissing(RuntimeError):
    """The sweep needs Ray, which is an optional extra."""


def grid(worlds: Iterable[str], gammas: Iterable[float], seeds: Iterable[int]) -> List[tuple]:
    """The cells (world, gamma, seed), in the order of the results table."""
    return list(itertools.product(worlds, gammas, seeds))


def run_sweep(*, worlds, gammas, seeds, route, episodes, eval_world, eval_seed, eval_episodes, out, serial=False, address=None, max_retries=3) -> List[dict]:
    """Runs the grid (on Ray unless ``serial``) and writes results.csv and results.md."""
    os.makedirs(out, exist_ok=True)
    out = os.path.abspath(out)
    cells = grid(worlds, gammas, seeds)
    args = [(w, route, float(g), int(s), int(episodes), eval_world or w, int(eval_seed), int(eval_episodes), out) for w, g, s in cells]
    if serial:
        rows = [run_cell(*a) for a in args]
    else:
        try:
            import ray
        except ImportError as e:
            raise RayMissing("Ray is not installed: install the package's [ray] extra (pip install './python[ray]' or pip install 'ray>=2.9'), or run the cells one after another with --serial") from e

        if not ray.is_initialized():
            ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
        # One CPU each: a cell is one training process; Ray retries a cell whose worker died.
        task = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(run_cell)
        rows = ray.get([task.remote(*a) for a in args])
    write_results(rows, out)
    return rows


def write_results(rows: List[dict], out: str) -> None:
    """results.csv and results.md, each written atomically (temp + rename)."""
    csv_path = os.path.join(out, "results.csv")
    tmp = csv_path + ".tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in COLUMNS})
    os.replace(tmp, csv_path)
    md = ["| train world | route | gamma | seed | episodes | eval world | eval seed | reward/step | collisions | tilt ok | presence ok |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        md.append(f"| {r['train_world']} | {r['route']} | {r['gamma']} | {r['seed']} | {r['episodes']} | {r['eval_world']} | {r['eval_seed']} | {r['mean_reward_per_step']:.4f} | {r['collision_rate']:.3f} | {r['tilt_in_bounds_rate']:.3f} | {r['presence_in_bounds_rate']:.3f} |")
    md_path = os.path.join(out, "results.md")
    with open(md_path + ".tmp", "w") as f:
        f.write("\n".join(md) + "\n")
    os.replace(md_path + ".tmp", md_path)


def _floats(s: str) -> List[float]:
    return [float(x) for x in s.split(",") if x.strip()]


def _ints(s: str) -> List[int]:
    return [int(x) for x in s.split(",") if x.strip()]


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="cinedrone-sweep", description="Grid of seeds x gamma x training world: train + evaluate as Ray tasks.")
    p.add_argument("--worlds", default="blockworld-train", help="training worlds, comma-separated (built-in names or world files)")
    p.add_argument("--route", default=None, help="route (default: each world's first)")
    p.add_argument("--gammas", default="0.3,0.9", help="discount factors, comma-separated")
    p.add_argument("--seeds", default="1,2", help="training seeds, comma-separated")
    p.add_argument("--episodes", type=int, default=300, help="training episodes per cell")
    p.add_argument("--eval-world", default=None, help="world to evaluate on (default: the training world)")
    p.add_argument("--eval-seed", type=int, default=4242, help="evaluation seed (never used for tuning)")
    p.add_argument("--eval-episodes", type=int, default=100)
    p.add_argument("--out", required=True, help="output directory (shared by every node on a cluster)")
    p.add_argument("--address", default=None, help="Ray address: none for a local Ray, 'auto' or host:port for a cluster")
    p.add_argument("--serial", action="store_true", help="run the cells one after another without Ray")
    p.add_argument("--max-retries", type=int, default=3)
    a = p.parse_args(argv)
    from . import CinedroneError

    try:
        rows = run_sweep(worlds=[w for w in a.worlds.split(",") if w], gammas=_floats(a.gammas), seeds=_ints(a.seeds), route=a.route, episodes=a.episodes, eval_world=a.eval_world, eval_seed=a.eval_seed, eval_episodes=a.eval_episodes, out=a.out, serial=a.serial, address=a.address, max_retries=a.max_retries)
    except (CinedroneError, RayMissing) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    with open(os.path.join(a.out, "results.md")) as f:
        print(f.read(), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
