"""Gymnasium's vector API in full: a bad batch changes nothing, reset_mask, per-key infos
with `_key` masks, render, SyncVectorEnv's seeding across autoresets, close, the vector
entry point, and Gymnasium's own vector checks."""

import numpy as np
import pytest

import gymnasium
from gymnasium.vector import SyncVectorEnv

import cinedrone

WORLD, ROUTE = "blockworld-train", "path"


def test_a_bad_action_leaves_every_env_as_it_was():
    v = cinedrone.VectorEnv(2, WORLD, ROUTE)
    twin = cinedrone.VectorEnv(2, WORLD, ROUTE)
    v.reset(seed=0)
    twin.reset(seed=0)
    for _ in range(3):
        v.step([1, 1])
        twin.step([1, 1])
    for bad in ([1, 9], [1, -1], [1], [1, 1, 1]):
        with pytest.raises((ValueError, cinedrone.CinedroneError)):
            v.step(bad)
    with pytest.raises(TypeError):
        v.step([1, "front"])
    # Nothing moved: the next steps equal the twin's, through the episode's end and an
    # autoreset.
    for _ in range(4):
        a = v.step([2, 3])
        b = twin.step([2, 3])
        np.testing.assert_array_equal(a[1], b[1])
        np.testing.assert_array_equal(a[0]["map"], b[0]["map"])
        assert (a[2] == b[2]).all() and (a[3] == b[3]).all()


def sync(n, **kw):
    return SyncVectorEnv([lambda: cinedrone.make(WORLD, ROUTE, **kw) for _ in range(n)])


def assert_same_step(a, b):
    (oa, ra, ta, ua, ia), (ob, rb, tb, ub, ib) = a, b
    for k in oa:
        np.testing.assert_array_equal(oa[k], ob[k])
    np.testing.assert_array_equal(ra, rb)
    np.testing.assert_array_equal(ta, tb)
    np.testing.assert_array_equal(ua, ub)
    assert set(ia) == set(ib)
    if "seed" in ia:
        np.testing.assert_array_equal(ia["seed"], ib["seed"])
        np.testing.assert_array_equal(ia["_seed"], ib["_seed"])
    if "reward" in ia:
        np.testing.assert_array_equal(ia["_reward"], ib["_reward"])
        np.testing.assert_array_equal(ia["reward"]["total"], ib["reward"]["total"])


@pytest.mark.parametrize("seed", [3, [11, 40]])
def test_equals_sync_vector_env_across_autoresets(seed):
    # Four episodes each (5 steps + an autoreset step): the autoresets' seeds come from each
    # env's own generator, as SyncVectorEnv's do.
    v, s = cinedrone.VectorEnv(2, WORLD, ROUTE), sync(2)
    ra, rb = v.reset(seed=seed), s.reset(seed=seed)
    for k in ra[0]:
        np.testing.assert_array_equal(ra[0][k], rb[0][k])
    np.testing.assert_array_equal(ra[1]["seed"], rb[1]["seed"])
    rng = np.random.default_rng(5)
    seen_autoreset = 0
    for _ in range(24):
        actions = rng.integers(0, 4, size=2)
        a, b = v.step(actions), s.step(actions)
        assert_same_step(a, b)
        seen_autoreset += int("seed" in a[4])
    assert seen_autoreset >= 3


def test_unseeded_reset_after_a_seeded_one_matches_sync():
    v, s = cinedrone.VectorEnv(2, WORLD, ROUTE), sync(2)
    v.reset(seed=8)
    s.reset(seed=8)
    a, b = v.reset(), s.reset()
    np.testing.assert_array_equal(a[1]["seed"], b[1]["seed"])
    np.testing.assert_array_equal(a[0]["map"], b[0]["map"])


def test_reset_mask_resets_only_the_masked_envs():
    v, s = cinedrone.VectorEnv(3, WORLD, ROUTE), sync(3)
    v.reset(seed=1)
    s.reset(seed=1)
    for _ in range(2):
        a, b = v.step([1, 2, 3]), s.step([1, 2, 3])
    mask = np.array([False, True, False])
    a = v.reset(seed=[None, 77, None], options={"reset_mask": mask})
    b = s.reset(seed=[None, 77, None], options={"reset_mask": mask})
    for k in a[0]:
        np.testing.assert_array_equal(a[0][k], b[0][k])
    assert a[1]["_seed"].tolist() == [False, True, False] and a[1]["seed"][1] == 77
    # Env 1 starts over (count 0, shot back); envs 0 and 2 are two steps into theirs.
    assert a[0]["count"].ravel()[1] == 0.0 and a[0]["count"].ravel()[0] > 0.0
    for _ in range(8):
        assert_same_step(v.step([0, 1, 2]), s.step([0, 1, 2]))
    with pytest.raises(ValueError, match="at least one True"):
        v.reset(options={"reset_mask": np.zeros(3, dtype=bool)})
    with pytest.raises(TypeError, match="dtype"):
        v.reset(options={"reset_mask": np.ones(3, dtype=int)})


def test_infos_are_per_key_arrays_with_masks():
    v = cinedrone.VectorEnv(2, WORLD, ROUTE)
    _, info = v.reset(seed=2)
    assert info["seed"].tolist() == [2, 3] and info["_seed"].tolist() == [True, True]
    _, rewards, _, _, info = v.step([1, 2])
    assert info["_reward"].tolist() == [True, True]
    np.testing.assert_array_equal(info["reward"]["total"], rewards)
    assert info["step"].tolist() == [1, 1]
    assert len(info["frames"][0]) == 60


def test_metadata_and_render():
    v = cinedrone.VectorEnv(2, WORLD, ROUTE, render_mode="rgb_array")
    assert "rgb_array" in v.metadata["render_modes"] and v.metadata["render_fps"] == 10
    v.reset(seed=4)
    frames = v.render()
    assert len(frames) == 2 and all(f.shape == (360, 640, 3) and f.dtype == np.uint8 for f in frames)
    s = sync(2, render_mode="rgb_array")
    s.reset(seed=4)
    v.step([1, 3])
    s.step([1, 3])
    for mine, theirs in zip(v.render(), s.render()):
        np.testing.assert_array_equal(mine, theirs)
    assert cinedrone.VectorEnv(1, WORLD, ROUTE).render() is None
    with pytest.raises(ValueError, match="render_mode"):
        cinedrone.VectorEnv(1, WORLD, ROUTE, render_mode="human")


def test_close_frees_the_envs():
    e = cinedrone.make(WORLD, ROUTE)
    e.reset(seed=0)
    e.close()
    with pytest.raises(cinedrone.CinedroneError, match="closed"):
        e.step(0)
    with pytest.raises(cinedrone.CinedroneError, match="closed"):
        e.reset(seed=0)
    v = cinedrone.VectorEnv(2, WORLD, ROUTE)
    v.reset(seed=0)
    v.close()
    assert v.closed
    with pytest.raises(cinedrone.CinedroneError, match="closed"):
        v.step([0, 0])


def test_make_vec_uses_the_vector_entry_point():
    v = gymnasium.make_vec("cinedrone/blockworld-train-path-v0", num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(v.unwrapped, cinedrone.VectorEnv) and v.num_envs == 3
    obs, _ = v.reset(seed=0)
    assert obs["map"].shape == (3, 24, 24)
    # Without a mode, the entry point is the default too.
    assert isinstance(gymnasium.make_vec("cinedrone/bigmap-pillar-v0", num_envs=2).unwrapped, cinedrone.VectorEnv)


def test_gymnasium_vector_checks():
    from gymnasium.utils.env_checker import data_equivalence

    v = cinedrone.VectorEnv(2, WORLD, ROUTE)
    obs, _ = v.reset(seed=0)
    assert v.observation_space.contains(obs)
    a1, _ = v.reset(seed=0)
    assert data_equivalence(obs, a1)
    for _ in range(7):
        obs, rewards, term, trunc, _ = v.step(v.action_space.sample())
        assert v.observation_space.contains(obs)
        assert rewards.shape == (2,) and term.dtype == bool and trunc.dtype == bool


def test_two_threads_on_one_env_take_turns():
    import threading

    env = cinedrone.make(WORLD, ROUTE)
    env.reset(seed=1)
    errors, rewards = [], []

    def worker():
        try:
            for _ in range(10):
                try:
                    rewards.append(env.step(1)[1])
                except cinedrone.CinedroneError as e:
                    # The episode ended under the other thread: reset and go on.
                    assert "ended" in str(e)
                    env.reset(seed=1)
        except Exception as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=worker) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == [] and len(rewards) >= 10
