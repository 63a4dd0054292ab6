"""Bad input raises Python exceptions with the CLI's messages; it never crashes the
interpreter."""

import subprocess

import pytest

import cinedrone


def cli_error(cli, *args):
    p = subprocess.run([cli, *args], capture_output=True, text=True)
    assert p.returncode == 2
    line = p.stderr.strip().splitlines()[-1]
    assert line.startswith("error: ")
    return line[len("error: "):]


def test_unknown_world(cli):
    msg = cli_error(cli, "eval", "--world", "atlantis", "--episodes", "1")
    with pytest.raises(cinedrone.CinedroneError) as e:
        cinedrone.make("atlantis")
    assert str(e.value) == msg


def test_unknown_route(cli):
    msg = cli_error(cli, "eval", "--world", "bigmap", "--route", "nowhere", "--episodes", "1")
    with pytest.raises(cinedrone.CinedroneError) as e:
        cinedrone.make("bigmap", "nowhere")
    assert str(e.value) == msg


def test_bad_config_file(cli, tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[drone]\nmax_speed = -3.0\n")
    msg = cli_error(cli, "eval", "--world", "blockworld-train", "--config", str(cfg), "--episodes", "1")
    with pytest.raises(cinedrone.CinedroneError) as e:
        cinedrone.make("blockworld-train", config=str(cfg))
    assert str(e.value) == msg
    assert "drone.max_speed" in msg


def test_bad_config_dict():
    # Named by the dict's keys, not by the TOML text the package checked it as.
    with pytest.raises(cinedrone.CinedroneError, match=r"^config\['drone'\]\['max_speed'\]: must be in"):
        cinedrone.make("blockworld-train", config={"drone": {"max_speed": -3.0}})
    with pytest.raises(cinedrone.CinedroneError, match="unsupported value"):
        cinedrone.make("blockworld-train", config={"drone": {"max_speed": object()}})


def test_good_config_dict_applies():
    env = cinedrone.make("blockworld-train", "path", config={"planner": {"kind": "direct"}})
    assert 'kind = "direct"' in env._sim.config_toml()


def test_wrong_action_types():
    env = cinedrone.make("blockworld-train", "path")
    with pytest.raises(cinedrone.CinedroneError, match="call reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(TypeError, match="action"):
        env.step("front")
    with pytest.raises(TypeError, match="action"):
        env.step(1.5)
    with pytest.raises(cinedrone.CinedroneError, match="must be 0-3"):
        env.step(7)
    # Still usable after the errors.
    env.step(1)


def test_bad_policy_callable_errors_propagate():
    def broken(obs):
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        cinedrone.evaluate("blockworld-train", "path", broken, episodes=1)
    with pytest.raises(cinedrone.CinedroneError, match="must be 0-3"):
        cinedrone.evaluate("blockworld-train", "path", lambda obs: 9, episodes=1)


def test_unknown_policy_name(cli):
    msg = cli_error(cli, "eval", "--world", "blockworld-train", "--policy", "genius", "--episodes", "1")
    with pytest.raises(cinedrone.CinedroneError) as e:
        cinedrone.evaluate("blockworld-train", "path", "genius", episodes=1)
    assert str(e.value) == msg


def test_sweep_without_ray_names_the_extra(tmp_path):
    import sys

    code = "import sys; sys.modules['ray'] = None; from cinedrone.sweep import main; sys.exit(main(['--out', sys.argv[1], '--seeds', '1', '--gammas', '0.9', '--episodes', '1']))"
    p = subprocess.run([sys.executable, "-c", code, str(tmp_path / "sweep")], capture_output=True, text=True)
    assert p.returncode == 2, p.stderr
    assert "Ray is not installed" in p.stderr and "[ray]" in p.stderr and "--serial" in p.stderr
    assert "Traceback" not in p.stderr


def test_bench_says_when_it_has_no_rust_row(tmp_path):
    import os
    import sys

    env = dict(os.environ, CARGO_TARGET_DIR=str(tmp_path), PATH=os.path.dirname(sys.executable))
    p = subprocess.run([sys.executable, "-m", "cinedrone.bench", "--episodes", "2"], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "skipped" in p.stdout and "no cinedrone binary" in p.stdout
    assert "SyncVectorEnv(2)" in p.stdout
