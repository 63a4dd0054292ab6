#!/usr/bin/env python3
"""Times the PyTorch twin of the DQN (`../shared/bench/torch_ref/bench.py`, its `Dqn`) on the
minibatches `cinedrone bench agent --batches-out FILE` timed: the same states, actions and
rewards, drawn from episodes, so both sides do the same work.

    THREADS=1 FTZ=1 /tmp/torchvenv/bin/python scripts/torch-bench-batches.py FILE

Prints `train@32` and `train@256` on the file's batches (median µs per full update: target
forward, loss, backward, Adam step, after WARM untimed ones; the batches taken in turn) and
`infer@1` over the states of the 32-batches. THREADS and FTZ as in the twin's README;
TORCH_REF names its folder (default ../shared/bench/torch_ref beside this checkout).
"""
import json
import os
import struct
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REF = os.environ.get("TORCH_REF", os.path.join(HERE, "..", "..", "shared", "bench", "torch_ref"))
sys.path.insert(0, REF)
# The twin's module runs its benchmarks at import unless ONLY names none of them.
os.environ.setdefault("ONLY", "batches")
import bench  # noqa: E402  (the twin: Net, Dqn, torch set-up from THREADS and FTZ)
import torch  # noqa: E402


def read_safetensors(path):
    """The file's tensors by name, as numpy arrays (F32 and I64 only, as bench agent writes)."""
    with open(path, "rb") as f:
        data = f.read()
    if len(data) < 8:
        sys.exit(f"{path}: not a SafeTensors file (shorter than its header length)")
    (n,) = struct.unpack("<Q", data[:8])
    try:
        header = json.loads(data[8:8 + n])
    except ValueError as e:
        sys.exit(f"{path}: not a SafeTensors file (header: {e})")
    base = 8 + n
    out = {}
    for name, t in header.items():
        if name == "__metadata__":
            continue
        dtype = {"F32": np.float32, "I64": np.int64}.get(t["dtype"])
        if dtype is None:
            sys.exit(f"{path}: tensor {name}: dtype {t['dtype']} is not F32 or I64")
        a, b = t["data_offsets"]
        out[name] = np.frombuffer(data[base + a:base + b], dtype=dtype).reshape(t["shape"]).copy()
    return out


def batches(tensors, size):
    """The file's batches of `size`, in index order, as the twin's `make_batch` dicts."""
    keys = ["h", "shot", "rep", "act", "rew", "nd", "h2", "shot2", "rep2"]
    out = []
    i = 0
    while f"{size}.{i}.h" in tensors:
        out.append({"b": size, **{k: tensors[f"{size}.{i}.{k}"] for k in keys}})
        i += 1
    return out


def time_train(pool):
    d = bench.Dqn()
    d.sync_target()
    for i in range(bench.WARM):
        d.train_step(pool[i % len(pool)], bench.GAMMA)
    v = []
    for i in range(bench.STEPS):
        t0 = time.perf_counter()
        d.train_step(pool[i % len(pool)], bench.GAMMA)
        v.append((time.perf_counter() - t0) * 1e6)
    v.sort()
    return bench.pct(v, .5), bench.pct(v, .1), bench.pct(v, .9)


def main():
    if len(sys.argv) != 2:
        sys.exit("usage: torch-bench-batches.py FILE (from cinedrone bench agent --batches-out FILE)")
    tensors = read_safetensors(sys.argv[1])
    for size in (32, 256):
        pool = batches(tensors, size)
        if not pool:
            sys.exit(f"{sys.argv[1]}: no batches of {size} (tensor {size}.0.h missing)")
        m, p10, p90 = time_train(pool)
        print(f"train@{size}: median {m:.1f} us  (p10 {p10:.1f}, p90 {p90:.1f}; {len(pool)} batches from the file)")
    d = bench.Dqn()
    states = [(b["h"][j], b["shot"][j], float(b["rep"][j, 0])) for b in batches(tensors, 32) for j in range(32)]
    v = []
    for i in range(bench.INF + 500):
        h, shot, rep = states[i % len(states)]
        t0 = time.perf_counter()
        d.infer(h, shot, rep)
        if i >= 500:
            v.append((time.perf_counter() - t0) * 1e6)
    v.sort()
    print(f"infer@1: median {bench.pct(v, .5):.1f} us  (p10 {bench.pct(v, .1):.1f}, p90 {bench.pct(v, .9):.1f}; Python call included)")


if __name__ == "__main__":
    main()
