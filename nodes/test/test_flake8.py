"""flake8 over the package, as ament_flake8 runs it for `colcon test` (ros2/examples' test_flake8.py)."""

from pathlib import Path

import pytest
from ament_flake8.main import main_with_errors

PACKAGE_ROOT = Path(__file__).resolve().parents[1]
LINE_LENGTH = "110"
"""The repository's line length (ruff's `line-length` in the root pyproject.toml), not ament's 99."""


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    rc, errors = main_with_errors(argv=["--linelength", LINE_LENGTH, str(PACKAGE_ROOT)])
    assert rc == 0, f"Found {len(errors)} code style errors / warnings:\n" + "\n".join(errors)
