"""The Gymnasium environment: Gymnasium's own checker, spaces, rendering, world files."""

import subprocess

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cinedrone


def test_check_env_builtin_world():
    env = cinedrone.make("blockworld-train", "path")
    check_env(env, skip_render_check=True)


def test_check_env_world_file(tmp_path, cli):
    path = tmp_path / "bw.world.toml"
    subprocess.run([cli, "export", "--world", "blockworld-test1", "--out", str(path)], check=True, capture_output=True)
    env = cinedrone.make(str(path), "path")
    check_env(env, skip_render_check=True)
    assert env.spec_world == "bw" or env.spec_world


def test_registered_ids_make_the_same_env():
    assert "cinedrone/blockworld-train-path-v0" in cinedrone.ENV_IDS
    assert "cinedrone/neighborhood-roam-v0" in cinedrone.ENV_IDS
    env = gymnasium.make("cinedrone/blockworld-train-path-v0")
    direct = cinedrone.make("blockworld-train", "path")
    o1, _ = env.reset(seed=5)
    o2, _ = direct.reset(seed=5)
    for k in o1:
        np.testing.assert_array_equal(o1[k], o2[k])
    r1 = env.step(2)[1]
    r2 = direct.step(2)[1]
    assert r1 == r2


def test_observation_matches_spec():
    env = cinedrone.make("blockworld-train", "path")
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert obs["map"].dtype == np.float32 and obs["map"].shape == (24, 24)
    # Grey levels / 255: every value is a multiple of 1/255.
    levels = obs["map"] * 255.0
    np.testing.assert_allclose(levels, np.round(levels), atol=1e-4)
    # An episode starts in back with c = 0.
    assert obs["shot"].tolist() == [1, 0, 0, 0] and obs["count"].tolist() == [0.0]
    # Motion: the drone starts at rest behind the actor, the camera's azimuth at the back
    # shot's (behind: sine 0, cosine -1).
    m = obs["motion"]
    assert m.shape == (9,) and m.dtype == np.float32
    assert m[3] == 0.0 and m[4] == 0.0
    assert m[0] < -0.5 and m[2] > 0.0
    assert m[8] == pytest.approx(-1.0, abs=0.05) and m[7] ** 2 + m[8] ** 2 == pytest.approx(1.0, abs=1e-5)
    obs, reward, terminated, truncated, info = env.step(1)
    assert obs["shot"].tolist() == [0, 1, 0, 0]
    # After a step toward the front shot the drone is moving and the camera has swung ahead.
    assert np.abs(obs["motion"][3:5]).max() > 0.0 and obs["motion"][8] > -1.0
    assert obs["count"][0] == pytest.approx(1 / env.steps_per_episode)
    assert set(info["reward"]) >= {"r_avg", "alpha", "r_discounted", "collided", "total"}
    assert info["reward"]["total"] == reward
    assert len(info["frames"]) == 60 and set(info["frames"][0]["metrics"]) >= {"tilt", "presence", "occlusion", "collision"}


def test_episode_truncates_at_its_time_limit():
    env = cinedrone.make("blockworld-train", "path")
    env.reset(seed=2)
    done = []
    for _ in range(env.steps_per_episode):
        _, _, terminated, truncated, _ = env.step(0)
        done.append((terminated, truncated))
    assert done[-1] == (False, True) and all(d == (False, False) for d in done[:-1])


def test_render_rgb_array():
    env = cinedrone.make("blockworld-train", "path", render_mode="rgb_array")
    env.reset(seed=3)
    first = env.render()
    assert first.shape == (360, 640, 3) and first.dtype == np.uint8
    env.step(1)
    second = env.render()
    assert second.shape == (360, 640, 3)
    # The camera moved: the picture changed.
    assert np.abs(first.astype(int) - second.astype(int)).mean() > 1.0
    assert cinedrone.make("blockworld-train", "path").render() is None


def test_unseeded_reset_is_reproducible_after_a_seeded_one():
    env = cinedrone.make("blockworld-train", "path")
    env.reset(seed=9)
    a, _ = env.reset()
    env.reset(seed=9)
    b, _ = env.reset()
    np.testing.assert_array_equal(a["map"], b["map"])


@pytest.mark.parametrize("mode", ["rgb_array", "rgb_array_list"])
def test_check_env_with_rendering(mode):
    # Through gymnasium.make, so the checker also tries the other render modes.
    env = gymnasium.make("cinedrone/blockworld-train-path-v0", render_mode=mode).unwrapped
    check_env(env)


def test_a_pickled_env_matches_the_original():
    import pickle

    from gymnasium.utils.env_match import check_environments_match

    env = cinedrone.make("blockworld-test1", "path")
    check_environments_match(env, pickle.loads(pickle.dumps(env)), num_steps=12, seed=21)
