#!/usr/bin/env python3
"""Flies a policy with `cinedrone fly` on `cinedrone sitl`, one episode per evaluation seed,
and compares each flown episode with `cinedrone eval` of the same episode (same world, route,
policy and seed): reward per step, collisions, shots, and fly's decision and plan times.

    scripts/fly_bench.py --world blockworld-test1 --route path --policy DIR --seeds 6060-6069 \
        [--speed 5] [--noise 2 --rate 1 --loss 0.05 --latency 50] [--config FILE] [--out rows.jsonl]

--config goes to fly and to eval alike (fly raises `[planner] safety_margin_m` to `[fly]
safety_margin_m`, 0.5 m by default, so give eval the same margin to compare like with like).

Prints one JSON object per episode, then a summary line. Needs the release binary
(target/release/cinedrone, or CINEDRONE_BIN).
"""
import argparse
import json
import os
import pathlib
import socket
import statistics
import subprocess
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
BIN = os.environ.get("CINEDRONE_BIN", str(REPO / "target" / "release" / "cinedrone"))


def free_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def seeds(spec):
    out = []
    for part in spec.split(","):
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


def fly_one(a, seed, tmp):
    port = free_port()
    rec = pathlib.Path(tmp) / f"rec-{seed}.json"
    log = pathlib.Path(tmp) / f"log-{seed}"
    sitl = [BIN, "sitl", "--world", a.world, "--route", a.route, "--listen", f"udp:127.0.0.1:{port}", "--seed", str(seed),
            "--speed", str(a.speed), "--record", str(rec), "--timeout", "120", "--actor-rate", str(a.rate), "--actor-noise", str(a.noise),
            "--loss", str(a.loss), "--latency", str(a.latency)]
    s = subprocess.Popen(sitl, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    time.sleep(0.3)
    f = subprocess.run([BIN, "fly", "--connect", f"udpout:127.0.0.1:{port}", "--world", a.world, "--policy", a.policy, "--log", str(log),
                        "--duration", "30.5", "--seed", str(seed)] + a.config_args, capture_output=True, text=True, timeout=300)
    try:
        s.wait(timeout=120)
    finally:
        s.kill()
    if f.returncode != 0 or not rec.exists():
        return {"seed": seed, "error": f.stderr.strip() or "no record"}
    flown = json.loads(rec.read_text())
    ev = json.loads(subprocess.run([BIN, "eval", "--world", a.world, "--route", a.route, "--policy", a.policy, "--episodes", "1",
                                    "--seed", str(seed), "--json"] + a.config_args, capture_output=True, text=True, check=True).stdout)
    summary = json.loads((log / "summary.json").read_text())["report"]
    return {
        "seed": seed,
        "flown": flown["mean_reward_per_step"],
        "eval": ev["mean_reward_per_step"],
        "diff": flown["mean_reward_per_step"] - ev["mean_reward_per_step"],
        "collision": flown["collision_rate"],
        "eval_collision": ev["collision_rate"],
        "same_shot_shares": flown["shot_shares"] == ev["shot_shares"],
        "shots": flown["flight"]["shots"],
        "decision_us": summary["decision_us"],
        "plan_us": summary["plan_us"],
        "lost": summary["link"]["lost"],
        "rtt_ms": summary["link"]["rtt_ms"],
        "safety_rejections": summary["safety_rejections"],
        "geofenced": summary["geofenced"],
    }


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--world", required=True)
    p.add_argument("--route", required=True)
    p.add_argument("--policy", required=True)
    p.add_argument("--seeds", required=True)
    p.add_argument("--speed", type=float, default=5.0)
    p.add_argument("--noise", type=float, default=0.0)
    p.add_argument("--rate", type=float, default=10.0)
    p.add_argument("--loss", type=float, default=0.0)
    p.add_argument("--latency", type=float, default=0.0)
    p.add_argument("--config")
    p.add_argument("--out")
    a = p.parse_args()
    a.config_args = ["--config", a.config] if a.config else []
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds(a.seeds):
            row = fly_one(a, seed, tmp)
            rows.append(row)
            print(json.dumps(row), flush=True)
    ok = [r for r in rows if "error" not in r]
    summary = {
        "world": a.world, "route": a.route, "policy": a.policy, "episodes": len(rows), "failed": len(rows) - len(ok),
        "speed": a.speed, "config": a.config, "noise_m": a.noise, "rate_hz": a.rate, "loss": a.loss, "latency_ms": a.latency,
        "flown_mean": statistics.mean(r["flown"] for r in ok) if ok else None,
        "eval_mean": statistics.mean(r["eval"] for r in ok) if ok else None,
        "max_abs_diff": max((abs(r["diff"]) for r in ok), default=None),
        "collisions": sum(r["collision"] > 0 for r in ok),
        "same_shot_shares": sum(r["same_shot_shares"] for r in ok),
        "decision_median_us": statistics.median(r["decision_us"][0] for r in ok) if ok else None,
        "decision_p99_max_us": max((r["decision_us"][1] for r in ok), default=None),
        "plan_median_us": statistics.median(r["plan_us"][0] for r in ok) if ok else None,
        "plan_p99_max_us": max((r["plan_us"][1] for r in ok), default=None),
    }
    print(json.dumps({"summary": summary}), flush=True)
    if a.out:
        pathlib.Path(a.out).write_text("".join(json.dumps(r) + "\n" for r in rows + [{"summary": summary}]))
    return 0 if not summary["failed"] else 1


if __name__ == "__main__":
    sys.exit(main())
