"""Shared fixtures: the project root and the bsg-hil binary (built by tools/test before pytest)."""

import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def root() -> pathlib.Path:
    return ROOT


@pytest.fixture(scope="session")
def bsg_hil() -> pathlib.Path:
    exe = pathlib.Path(os.environ.get("BSG_HIL", ROOT / "target" / "release" / "bsg-hil"))
    if not exe.exists():
        subprocess.run(["cargo", "build", "--release", "--quiet"], cwd=ROOT, check=True)
    return exe
