"""Shared fixtures: the `cinedrone` binary the CLI-equivalence tests compare against."""

import os
import pathlib
import shutil

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]


def cli_binary() -> str:
    """The release binary of this checkout (built by `cargo test --release` before pytest)."""
    if os.environ.get("CINEDRONE_BIN"):
        return os.environ["CINEDRONE_BIN"]
    target = pathlib.Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    path = target / "release" / "cinedrone"
    if path.exists():
        return str(path)
    found = shutil.which("cinedrone")
    if found:
        return found
    pytest.skip("no cinedrone binary: build it with `cargo build --release` or set CINEDRONE_BIN")


@pytest.fixture(scope="session")
def cli():
    return cli_binary()
