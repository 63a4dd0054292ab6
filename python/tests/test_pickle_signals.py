"""Envs pickle and deep-copy (into spawned workers too), Ctrl-C stops a training run with its
checkpoint saved, `run_cli` answers --help/--version, config dict errors name the dict's
keys, `evaluate` prints nothing and can hand a callable the flat observation, names in the
ids' WORLD-ROUTE form, and real-time video frames."""

import copy
import json
import os
import pickle
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import gymnasium

import cinedrone

WORLD, ROUTE = "blockworld-train", "path"


def rollout(env, actions):
    out = []
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        out.append((obs["map"].copy(), r, term, trunc))
        if term or trunc:
            obs, _ = env.reset()
    return out


def test_pickle_and_deepcopy_mid_episode_continue_bit_for_bit():
    env = cinedrone.make(WORLD, ROUTE)
    env.reset(seed=12)
    env.step(1)
    env.step(2)
    for clone in (pickle.loads(pickle.dumps(env)), copy.deepcopy(env)):
        # The clone continues exactly as the original, unseeded resets included (the
        # generator's state travels too).
        actions = [3, 0, 1, 1, 2, 2, 0]
        state = pickle.dumps(env)
        a = rollout(clone, actions)
        b = rollout(pickle.loads(state), actions)
        for (ma, ra, ta, ua), (mb, rb, tb, ub) in zip(a, b):
            np.testing.assert_array_equal(ma, mb)
            assert (ra, ta, ua) == (rb, tb, ub)


def test_a_copy_equals_the_original():
    env = cinedrone.make(WORLD, ROUTE)
    env.reset(seed=4)
    env.step(2)
    clone = pickle.loads(pickle.dumps(env))
    for a in [1, 3, 0]:
        x, y = env.step(a), clone.step(a)
        assert x[1] == y[1] and x[2:4] == y[2:4]
        np.testing.assert_array_equal(x[0]["map"], y[0]["map"])
    assert clone._sim.config_toml() == env._sim.config_toml()


def test_vector_env_pickles():
    v = cinedrone.VectorEnv(2, WORLD, ROUTE, config={"planner": {"kind": "direct"}})
    v.reset(seed=[5, 6])
    v.step([1, 2])
    w = pickle.loads(pickle.dumps(v))
    for _ in range(6):
        a, b = v.step([3, 0]), w.step([3, 0])
        np.testing.assert_array_equal(a[1], b[1])
        np.testing.assert_array_equal(a[0]["map"], b[0]["map"])
    assert 'kind = "direct"' in w._sim.config_toml()


def test_a_closed_env_cannot_be_pickled():
    env = cinedrone.make(WORLD, ROUTE)
    env.close()
    with pytest.raises(cinedrone.CinedroneError, match="closed"):
        pickle.dumps(env)


def test_world_file_env_pickles_by_absolute_path(tmp_path, cli, monkeypatch):
    path = tmp_path / "bw.world.toml"
    subprocess.run([cli, "export", "--world", "blockworld-test1", "--out", str(path)], check=True, capture_output=True)
    monkeypatch.chdir(tmp_path)
    env = cinedrone.make("bw.world.toml", "path")
    env.reset(seed=1)
    state = pickle.dumps(env)
    monkeypatch.chdir("/")
    clone = pickle.loads(state)
    assert clone.step(1)[1] == env.step(1)[1]


def test_async_vector_env_with_spawn_equals_sync():
    from functools import partial

    fns = [partial(cinedrone.make, WORLD, ROUTE) for _ in range(2)]
    asyn = gymnasium.vector.AsyncVectorEnv(fns, context="spawn")
    try:
        syn = gymnasium.vector.SyncVectorEnv(fns)
        a, b = asyn.reset(seed=3), syn.reset(seed=3)
        np.testing.assert_array_equal(a[0]["map"], b[0]["map"])
        for _ in range(7):
            x, y = asyn.step([1, 2]), syn.step([1, 2])
            np.testing.assert_array_equal(x[1], y[1])
            np.testing.assert_array_equal(x[0]["map"], y[0]["map"])
    finally:
        asyn.close()


def test_make_vec_async_spawn_and_prefixed_ids_find_the_package():
    v = gymnasium.make_vec("cinedrone/blockworld-train-path-v0", num_envs=2, vectorization_mode="async", vector_kwargs={"context": "spawn"})
    try:
        obs, _ = v.reset(seed=0)
        assert obs["map"].shape == (2, 24, 24)
    finally:
        v.close()
    # A fresh interpreter that never imported cinedrone: the prefixed id imports it.
    code = "import gymnasium; e = gymnasium.make('cinedrone:cinedrone/blockworld-train-path-v0'); e.reset(seed=0); print(e.step(1)[1])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    direct = cinedrone.make(WORLD, ROUTE)
    direct.reset(seed=0)
    assert float(out) == direct.step(1)[1]


def test_ctrl_c_stops_training_with_the_checkpoint_saved(tmp_path):
    out = tmp_path / "run"
    # A process started with SIGINT ignored (a background job of a non-interactive shell, a
    # nohup'd CI agent) passes that on, and Python then installs no handler of its own: the
    # child restores Python's, as an interactive session has it, so the test measures
    # cinedrone and not how the suite was launched.
    script = textwrap.dedent(
        f"""
        import signal
        signal.signal(signal.SIGINT, signal.default_int_handler)
        import cinedrone
        cinedrone.train("blockworld-train", "path", {str(out)!r}, episodes=5000, seed=1, config={{"planner": {{"kind": "direct"}}, "agent": {{"batch_size": 8}}}})
        """
    )
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (out / "config.toml").exists():
        assert p.poll() is None, p.communicate()
        assert time.time() < deadline
        time.sleep(0.1)
    time.sleep(1.5)
    t = time.time()
    p.send_signal(signal.SIGINT)
    try:
        _, err = p.communicate(timeout=60)
    finally:
        # A run that did not stop must not go on training after the test has failed.
        if p.poll() is None:
            p.kill()
    stopped_in = time.time() - t
    assert p.returncode != 0
    assert "KeyboardInterrupt" in err
    assert "continues the run (--resume)" in err
    # Stopped after the episode in flight (an episode takes well under a second here).
    assert stopped_in < 10, stopped_in
    rows = (out / "metrics.csv").read_text().strip().splitlines()
    done = len(rows) - 1
    assert 0 < done < 5000
    for f in ["checkpoint.bin", "model.safetensors"]:
        assert (out / f).exists()
    # The saved run continues.
    cinedrone.train("blockworld-train", "path", out, episodes=done + 2, seed=1, resume=True)
    assert len((out / "metrics.csv").read_text().strip().splitlines()) - 1 == done + 2


def test_run_cli_help_and_version_print_and_return(capsys):
    cinedrone.run_cli(["--version"])
    assert capsys.readouterr().out.strip() == f"cinedrone {cinedrone.__version__}"
    cinedrone.run_cli(["--help"])
    assert "Usage: cinedrone" in capsys.readouterr().out
    cinedrone.run_cli(["eval", "--help"])
    assert "--episodes" in capsys.readouterr().out
    with pytest.raises(cinedrone.CinedroneError, match="unrecognized|unexpected"):
        cinedrone.run_cli(["eval", "--nosuch"])


def test_run_cli_commands_left_out_of_the_package_say_where_they_are():
    with pytest.raises(cinedrone.CinedroneError, match="cinedrone binary|unrecognized"):
        cinedrone.run_cli(["sitl", "--world", "blockworld-train"])


def test_config_dict_errors_name_the_dict_keys():
    with pytest.raises(cinedrone.CinedroneError) as e:
        cinedrone.make(WORLD, config={"nosuch": {}})
    msg = str(e.value)
    assert "nosuch" in msg and "line 1" not in msg
    with pytest.raises(cinedrone.CinedroneError) as e:
        cinedrone.make(WORLD, config={"time": {"steps_per_episode": 10**30}})
    msg = str(e.value)
    assert "config['time']['steps_per_episode']" in msg and "out of range" in msg and "floating" not in msg
    with pytest.raises(cinedrone.CinedroneError) as e:
        cinedrone.make(WORLD, config={"drone": {"max_speed": "fast"}})
    msg = str(e.value)
    assert "drone" in msg and "max_speed" in msg and "line" not in msg
    with pytest.raises(cinedrone.CinedroneError, match=r"config\['drone'\]\['max_speed'\]: unsupported value"):
        cinedrone.make(WORLD, config={"drone": {"max_speed": object()}})
    # train() and evaluate() check the dict the same way, before running anything.
    with pytest.raises(cinedrone.CinedroneError, match="out of range"):
        cinedrone.evaluate(WORLD, ROUTE, "back", episodes=1, config={"time": {"steps_per_episode": 10**30}})


def test_evaluate_prints_nothing(capfd):
    rec = cinedrone.evaluate(WORLD, ROUTE, "back", episodes=2, seed=3)
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    assert rec["policy"] == "back" and rec["episodes"] == 2


def test_evaluate_flattened_observation():
    seen = []

    def policy(obs):
        seen.append(obs)
        return 1

    rec = cinedrone.evaluate(WORLD, ROUTE, policy, episodes=1, seed=2, flatten=True)
    assert seen[0].shape == (24 * 24 + 4 + 1 + 9,) and seen[0].dtype == np.float32
    env = cinedrone.make(WORLD, ROUTE)
    obs, _ = env.reset(seed=2)
    np.testing.assert_array_equal(seen[0], gymnasium.spaces.flatten(env.observation_space, obs).astype(np.float32))
    assert rec == cinedrone.evaluate(WORLD, ROUTE, "front", episodes=1, seed=2) | {"policy": "policy"}


def test_names_in_the_ids_form():
    a = cinedrone.make("neighborhood-train")
    assert (a.spec_world, a.spec_route) == ("neighborhood", "train")
    b = cinedrone.make("blockworld-train")
    assert (b.spec_world, b.spec_route) == ("blockworld-train", "path")
    c = cinedrone.make("cinedrone/bigmap-pillar-v0")
    assert (c.spec_world, c.spec_route) == ("bigmap", "pillar")
    v = cinedrone.VectorEnv(1, "blockworld-train-path")
    assert v._sim.route == "path"
    with pytest.raises(cinedrone.CinedroneError, match="unknown world|atlantis"):
        cinedrone.make("atlantis-train")


def test_rgb_array_list_gives_the_camera_rate():
    env = cinedrone.make(WORLD, ROUTE, render_mode="rgb_array_list")
    assert env.metadata["render_fps"] == 10
    env.reset(seed=1)
    env.step(1)
    frames = env.render()
    # The reset's frame, then 60 frames of the 6 s step.
    assert len(frames) == 1 + 60 and frames[0].shape == (360, 640, 3)
    assert env.render() == []
    slow = cinedrone.make(WORLD, ROUTE, render_mode="rgb_array_list", render_fps=2)
    assert slow.metadata["render_fps"] == 2
    slow.reset(seed=1)
    slow.step(1)
    frames2 = slow.render()
    assert len(frames2) == 1 + 12
    # Every fifth camera frame, ending with the step's last.
    np.testing.assert_array_equal(frames2[-1], frames[-1])
    np.testing.assert_array_equal(frames2[1], frames[5])
    with pytest.raises(ValueError, match="render_fps"):
        cinedrone.make(WORLD, ROUTE, render_mode="rgb_array_list", render_fps=3)


def duration_s(path) -> float:
    probe = subprocess.run(["ffprobe", "-v", "error", "-show_entries", "format=duration", "-of", "csv=p=0", str(path)], capture_output=True, text=True, check=True)
    return float(probe.stdout)


def test_record_video_plays_in_real_time(tmp_path):
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(cinedrone.make(WORLD, ROUTE, render_mode="rgb_array"), str(tmp_path / "rv"), episode_trigger=lambda i: True, disable_logger=True)
    env.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(1)
        done = term or trunc
    env.close()
    # One frame a step, each held for its 6 s: the reset's and five steps' frames, 36 s.
    (video,) = (tmp_path / "rv").glob("*.mp4")
    assert abs(duration_s(video) - 36.0) < 1.0


def test_rgb_array_list_frames_make_a_real_time_clip(tmp_path):
    moviepy = pytest.importorskip("moviepy")
    env = cinedrone.make(WORLD, ROUTE, render_mode="rgb_array_list", render_fps=5)
    env.reset(seed=0)
    for _ in range(env.steps_per_episode):
        env.step(2)
    frames = env.render()
    assert len(frames) == 1 + 5 * 30
    path = tmp_path / "clip.mp4"
    moviepy.ImageSequenceClip(frames, fps=env.metadata["render_fps"]).write_videofile(str(path), logger=None)
    # 151 frames at 5 fps: the episode's 30 s (and the first frame's fifth of a second).
    assert abs(duration_s(path) - 30.2) < 0.3


def test_reproduce_under_python_runs_its_jobs_with_the_binary_not_the_interpreter(cli, tmp_path, monkeypatch):
    # This process is the Python interpreter; re-running it with `train ...` would fail.
    monkeypatch.delenv("CINEDRONE_BIN", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    with pytest.raises(cinedrone.CinedroneError, match="CINEDRONE_BIN"):
        cinedrone.run_cli(["reproduce", "--smoke", "--out", str(tmp_path / "none")])
    monkeypatch.setenv("CINEDRONE_BIN", cli)
    out = tmp_path / "rep"
    cinedrone.run_cli(["reproduce", "--smoke", "--out", str(out)])
    results = json.loads((out / "results.json").read_text())
    assert results["table1"] and results["meta"]["code_version"].startswith(cinedrone.__version__)
