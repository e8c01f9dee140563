"""Docstring conventions over the package, as ament_pep257 checks them (ros2/examples' test_pep257.py)."""

from pathlib import Path

import pytest
from ament_pep257.main import main

PACKAGE_ROOT = Path(__file__).resolve().parents[1]
SUMMARY_ON_THE_OPENING_LINE = "D213"
"""ament's convention wants a multi-line docstring's summary on its second line; this repository
writes it on the opening line (PEP 257 allows either, and ament already ignores the opposite, D212)."""


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    rc = main(argv=[str(PACKAGE_ROOT), "--add-ignore", SUMMARY_ON_THE_OPENING_LINE])
    assert rc == 0, "Found code style errors / warnings"
