"""Shared helpers: the CLI binary to compare messages and run directories with."""

import os
import shutil

import pytest


@pytest.fixture(scope="session")
def cli():
    """The `delayrl` binary (DELAYRL_BIN, else target/release/delayrl), or skip."""
    path = os.environ.get("DELAYRL_BIN") or os.path.join(
        os.path.dirname(__file__), "..", "..", "target", "release", "delayrl"
    )
    path = os.path.abspath(path)
    if not os.path.exists(path) and shutil.which("delayrl") is None:
        pytest.skip("the delayrl CLI is not built (cargo build --release)")
    return path if os.path.exists(path) else shutil.which("delayrl")
