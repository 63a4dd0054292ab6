"""Python and the CLI fly the same episodes: the same actions give the same rewards, bit for
bit (`reset(seed=S)` is episode 0 of `cinedrone eval --seed S`)."""

import json
import subprocess

import pytest

import cinedrone


@pytest.mark.parametrize("world,route", [("blockworld-train", "path"), ("bigmap", "pillar")])
@pytest.mark.parametrize("seed", [0, 7, 1212])
def test_fixed_shots_match_cli_bit_for_bit(cli, world, route, seed):
    out = subprocess.run([cli, "eval", "--world", world, "--route", route, "--policy", "back,front,left,right", "--episodes", "1", "--seed", str(seed), "--json"], check=True, capture_output=True, text=True).stdout
    records = {r["policy"]: r for r in json.loads(out)["records"]}
    env = cinedrone.make(world, route)
    for action, name in enumerate(cinedrone.SHOTS):
        env.reset(seed=seed)
        total, steps = 0.0, 0
        while True:
            _, reward, terminated, truncated, _ = env.step(action)
            total += reward
            steps += 1
            if terminated or truncated:
                break
        assert total == records[name]["mean_episode_return"], (name, seed)
        assert steps == records[name]["decisions"]


def test_action_sequences_match_the_rust_evaluator():
    # A varying sequence played by a Python callable through the Rust evaluator (the CLI's
    # episode loop and seeds) and stepped by hand in the Gymnasium env.
    seq = [1, 2, 2, 3, 0]
    for seed in [3, 11]:
        env = cinedrone.make("blockworld-test2", "path")
        env.reset(seed=seed)
        rewards = [env.step(a)[1] for a in seq]
        calls = []

        def policy(obs):
            calls.append(1)
            return seq[len(calls) - 1]

        rec = cinedrone.evaluate("blockworld-test2", "path", policy, episodes=1, seed=seed)
        assert rec["mean_episode_return"] == sum(rewards)
        assert rec["policy"] == "policy"
