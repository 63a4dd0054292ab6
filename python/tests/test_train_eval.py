"""train/evaluate call the Rust training and evaluation and return what the CLI writes."""

import os

import cinedrone


def test_train_then_evaluate(tmp_path):
    out = tmp_path / "run"
    run = cinedrone.train("blockworld-train", "path", out, episodes=3, seed=1, config={"agent": {"batch_size": 8}})
    assert run == str(out)
    for f in ["model.safetensors", "config.toml", "metrics.csv"]:
        assert os.path.exists(os.path.join(run, f)), f
    rec = cinedrone.evaluate("blockworld-train", "path", run, episodes=2, seed=4242)
    assert rec["episodes"] == 2 and rec["seed"] == 4242 and rec["world"] == "blockworld-train"
    assert -1.0 <= rec["mean_reward_per_step"] <= 10.0
    # The trained network as a lookahead director: it flies each shot through a guess first.
    look = cinedrone.evaluate("blockworld-train", "path", "lookahead-1:" + run, episodes=2, seed=4242, config={"planner": {"kind": "direct"}})
    assert look["policy"] == "lookahead-1:" + run and look["episodes"] == 2 and look["collision_rate"] == 0.0


def test_the_generalist_preset_trains_across_worlds(tmp_path):
    out = tmp_path / "gen"
    cinedrone.train(None, None, out, episodes=2, seed=1, preset="generalist", config={"agent": {"batch_size": 8}, "time": {"steps_per_episode": 2}})
    written = open(os.path.join(out, "config.toml")).read()
    assert "[mix]" in written and "mirror_replay = true" in written and "batch_size = 8" in written


def test_an_assisted_run_asks_its_budget_and_its_model_trains(tmp_path):
    out = tmp_path / "assisted"
    small = {"agent": {"batch_size": 8}, "time": {"steps_per_episode": 2}, "assist": {"warmup": 4, "model": {"members": 2, "max_updates": 300}}}
    cinedrone.train("blockworld-train", "path", out, episodes=6, seed=1, config=small, reward="raters", assist_budget=6)
    rows = open(os.path.join(out, "assist.csv")).read().splitlines()[1:]
    assert len(rows) == 12 and sum(r.split(",")[2] in ("warmup", "doubt", "random") for r in rows) == 6
    again = tmp_path / "from-model"
    cinedrone.train("blockworld-train", "path", again, episodes=2, seed=1, config={"time": {"steps_per_episode": 2}}, reward="model:" + os.path.join(out, "reward_model.json"))
    assert 'reward_source = "model"' in open(os.path.join(again, "config.toml")).read()


def test_callable_equals_builtin():
    # A Python policy that always films from behind scores exactly what `back` scores.
    builtin = cinedrone.evaluate("blockworld-train", "path", "back", episodes=3, seed=8)
    mine = cinedrone.evaluate("blockworld-train", "path", lambda obs: 0, episodes=3, seed=8, name="back")
    assert mine == builtin
