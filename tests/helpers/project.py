"""The checkout the tests run in, and the `dcur` command run as a separate process."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def run_dcur(args: list[str], env: dict[str, str] | None = None,
             timeout: float = 600) -> subprocess.CompletedProcess:
    """`dcur ARGS` as a separate process, output captured."""
    return subprocess.run([sys.executable, "-m", "dcur_ros.cli", *args], env=env, capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)
