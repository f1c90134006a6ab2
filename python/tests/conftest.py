"""Shared helpers of the Python package's tests: small, seeded, fast."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def coopmerge_bin() -> str:
    """The `coopmerge` CLI: $COOPMERGE_BIN, else the workspace's release build."""
    path = os.environ.get("COOPMERGE_BIN") or str(REPO / "target" / "release" / "coopmerge")
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        found = shutil.which("coopmerge")
        if found is None:
            pytest.fail(
                f"the coopmerge CLI is not at {path}: build it with `cargo build --release` "
                "or set COOPMERGE_BIN"
            )
        path = found
    return path


def run_cli(*args: str) -> str:
    out = subprocess.run([coopmerge_bin(), *args], check=True, capture_output=True, text=True)
    return out.stdout
