"""The node package's own ament linter tests (nodes/test), run as `colcon test` would run them."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

NODES_DIR = Path(__file__).resolve().parents[1] / "nodes"


@pytest.mark.timeout(120)
def test_ament_flake8_and_pep257_pass_on_the_node_package():
    result = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist", "test"],
        cwd=NODES_DIR, capture_output=True, text=True, timeout=110,
    )
    assert result.returncode == 0, result.stdout[-6000:] + result.stderr[-2000:]
    assert "2 passed" in result.stdout, result.stdout
