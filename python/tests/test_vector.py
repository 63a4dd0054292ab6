"""VectorEnv: the same results as n single envs, and next-step autoreset."""

import numpy as np

import cinedrone


def test_vector_env_equals_single_envs():
    n = 3
    venv = cinedrone.VectorEnv(n, "blockworld-train", "path")
    obs, _ = venv.reset(seed=[4, 5, 6])
    singles = [cinedrone.make("blockworld-train", "path") for _ in range(n)]
    sobs = [e.reset(seed=s)[0] for e, s in zip(singles, [4, 5, 6])]
    for i in range(n):
        np.testing.assert_array_equal(obs["map"][i], sobs[i]["map"])
    rng = np.random.default_rng(0)
    for _ in range(5):
        actions = rng.integers(0, 4, size=n)
        obs, rewards, term, trunc, _ = venv.step(actions)
        for i, e in enumerate(singles):
            o, r, te, tr, _ = e.step(int(actions[i]))
            assert rewards[i] == r
            assert (term[i], trunc[i]) == (te, tr)
            np.testing.assert_array_equal(obs["map"][i], o["map"])
            np.testing.assert_array_equal(obs["shot"][i], o["shot"])
            np.testing.assert_array_equal(obs["motion"][i], o["motion"])


def test_vector_env_autoresets_on_the_next_step():
    venv = cinedrone.VectorEnv(2, "blockworld-train", "path")
    venv.reset(seed=1)
    steps = 5
    for k in range(steps):
        obs, rewards, term, trunc, info = venv.step([1, 2])
    assert trunc.all()
    assert venv.observation_space.contains(obs)
    # The next step resets instead of stepping: reward 0, a fresh episode in back, c = 0.
    obs, rewards, term, trunc, info = venv.step([3, 3])
    assert rewards.tolist() == [0.0, 0.0] and not term.any() and not trunc.any()
    assert obs["shot"].tolist() == [[1, 0, 0, 0], [1, 0, 0, 0]] and obs["count"].ravel().tolist() == [0.0, 0.0]
    # ...and its info is the reset's: each env's episode seed.
    assert set(info) == {"seed", "_seed"} and info["_seed"].tolist() == [True, True]
    obs, rewards, term, trunc, info = venv.step([3, 3])
    assert obs["shot"].tolist() == [[0, 0, 0, 1], [0, 0, 0, 1]]
