"""The set-up step is idempotent: a second run does not rebuild the interfaces."""

from __future__ import annotations

import subprocess

import pytest

from tests.helpers.project import ROOT

pytestmark = pytest.mark.timeout(600)


def test_second_setup_run_skips_everything():
    first = subprocess.run(["bash", "scripts/setup.sh"], cwd=ROOT, capture_output=True, text=True)
    assert first.returncode == 0, first.stdout + first.stderr
    generated = next((ROOT / ".venv").glob("lib/python3*/site-packages/dcur_interfaces/msg/_transition.py"))
    before = generated.stat().st_mtime_ns
    second = subprocess.run(["bash", "scripts/setup.sh"], cwd=ROOT, capture_output=True, text=True)
    assert second.returncode == 0, second.stdout + second.stderr
    assert "interfaces up to date" in second.stdout
    assert "wheels up to date" in second.stdout
    assert "building interfaces" not in second.stdout
    assert generated.stat().st_mtime_ns == before
