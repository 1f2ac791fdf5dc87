"""Shared fixtures: the repository, the CLI binary the package is checked against, and a
scratch directory."""

import os
import pathlib
import subprocess

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
FIXTURES = REPO / "tests" / "fixtures"


@pytest.fixture(scope="session")
def cli():
    """The `trajguide` binary: $TRAJGUIDE_CLI (`.ci/run` points it at the test build's
    binary), or the workspace's release build."""
    path = pathlib.Path(
        os.environ.get("TRAJGUIDE_CLI", REPO / "target" / "release" / "trajguide")
    )
    if not path.exists():
        pytest.fail(f"{path} is missing: build it with `cargo build --release -p trajguide-tools`")

    def run(*args, stdin=None, cwd=None):
        out = subprocess.run(
            [str(path), *map(str, args)],
            input=stdin,
            capture_output=True,
            cwd=cwd,
            check=False,
        )
        assert out.returncode == 0, out.stderr.decode()
        return out

    return run
