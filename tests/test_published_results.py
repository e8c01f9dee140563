"""The published results rebuild: `dcur report` on a results page's committed per-run files
gives the tables that page publishes."""

from __future__ import annotations

from pathlib import Path

import pytest

from dcur_ros import cli

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"

PUBLISHED = [
    # (runs folder, published report folder, extra `dcur report` arguments)
    ("pilot/runs", "pilot/report", []),
    ("hopper-paper-scale/runs", "hopper-paper-scale/report", []),
    ("hopper-paper-scale/runs", "hopper-paper-scale/report-dcur-code", ["--conventions", "dcur-code"]),
]


@pytest.mark.parametrize(("runs", "published", "options"), PUBLISHED, ids=[p[1] for p in PUBLISHED])
def test_a_results_page_rebuilds_from_its_committed_files(tmp_path: Path, runs: str, published: str,
                                                          options: list[str]) -> None:
    assert cli.main(["report", str(RESULTS / runs), "--out", str(tmp_path), "--no-figures", *options]) == 0
    for name in ("table.csv", "q_peaks.md"):
        rebuilt = (tmp_path / name).read_text().splitlines()
        expected = (RESULTS / published / name).read_text().splitlines()
        # The first line of a markdown file is the report's --title.
        skip = 1 if name.endswith(".md") else 0
        assert rebuilt[skip:] == expected[skip:], f"{published}/{name} is not what its runs give"
