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


def test_the_generalist_preset_trains_across_worlds(tmp_path):
    out = tmp_path / "gen"
    cinedrone.train(None, None, out, episodes=2, seed=1, preset="generalist", config={"agent": {"batch_size": 8}, "time": {"steps_per_episode": 2}})
    written = open(os.path.join(out, "config.toml")).read()
    assert "[mix]" in written and "mirror_replay = true" in written and "batch_size = 8" in written


def test_callable_equals_builtin():
    # A Python policy that always films from behind scores exactly what `back` scores.
    builtin = cinedrone.evaluate("blockworld-train", "path", "back", episodes=3, seed=8)
    mine = cinedrone.evaluate("blockworld-train", "path", lambda obs: 0, episodes=3, seed=8, name="back")
    assert mine == builtin
