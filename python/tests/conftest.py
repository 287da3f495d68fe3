"""Quick-profile data and artifacts, made once per test session by the real binary (as the
Rust tests make theirs), in a temporary folder that is the working directory of the tests.

CYCLESAFE_BIN names the binary (default: target/debug/cyclesafe of this checkout)."""

import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


def binary() -> pathlib.Path:
    path = pathlib.Path(os.environ.get("CYCLESAFE_BIN", ROOT / "target" / "debug" / "cyclesafe"))
    if not path.exists():
        pytest.exit(f"{path} is missing: build it first (cargo build), or set CYCLESAFE_BIN", returncode=2)
    return path


class Fixture:
    """The folder, and the binary run in it with the quick profile."""

    def __init__(self, root: pathlib.Path) -> None:
        self.root = root
        self.artifacts = root / "artifacts" / "quick"
        self.bin = binary()

    def run(self, *args: str, check: bool = True) -> subprocess.CompletedProcess:
        done = subprocess.run(
            [str(self.bin), "--profile", "quick", *args],
            cwd=self.root,
            capture_output=True,
            text=True,
            timeout=900,
        )
        if check and done.returncode != 0:
            raise AssertionError(f"cyclesafe {' '.join(args)} failed:\n{done.stderr}")
        return done


@pytest.fixture(scope="session")
def fixture(tmp_path_factory) -> Fixture:
    root = tmp_path_factory.mktemp("quick")
    f = Fixture(root)
    f.run("data", "ensure")
    f.run("precompute")
    # The package reads the configuration relative to the working directory, as the
    # command line does.
    os.chdir(root)
    return f
