"""Published results: `scripts/publish_results.sh` copies a sweep's small files, and `dcur report`
on a results page's committed per-run files gives the tables that page publishes."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from dcur_ros import cli

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"

PUBLISHED = [
    # (runs folder, published report folder, extra `dcur report` arguments)
    ("pilot/runs", "pilot/report", []),
    ("demo/runs", "demo/report", []),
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


def test_publishing_copies_the_small_files_of_every_run_or_of_those_under_a_folder(tmp_path: Path) -> None:
    script = Path(__file__).resolve().parents[1] / "scripts" / "publish_results.sh"
    sweep = tmp_path / "sweep"
    small = ("config.json", "progress.csv", "test_returns.csv", "status.json")
    for run in ("teachers/t", "students/a/s1", "students/b/s2"):
        for name in (*small, "policy.pt", "checkpoint/config.json", "bag/metadata.yaml"):
            (sweep / run / name).parent.mkdir(parents=True, exist_ok=True)
            (sweep / run / name).write_text(run)
        config = {"bag": str(sweep / "teachers/t/bag"), "out": str(sweep / run),
                  "cohort": {"out": str(sweep)}, "note": f"{sweep}x stays"}
        (sweep / run / "config.json").write_text(json.dumps(config))

    def publish(dest: Path, *under: str) -> subprocess.CompletedProcess:
        return subprocess.run(["bash", str(script), str(sweep), str(dest), *under], capture_output=True,
                              text=True)

    assert publish(tmp_path / "all").returncode == 0
    copied = sorted(str(p.relative_to(tmp_path / "all")) for p in (tmp_path / "all").rglob("*")
                    if p.is_file())
    assert copied == sorted(f"{run}/{name}" for run in ("students/a/s1", "students/b/s2", "teachers/t")
                            for name in small)
    published = json.loads((tmp_path / "all" / "students/a/s1/config.json").read_text())
    assert published == {"bag": "teachers/t/bag", "out": "students/a/s1", "cohort": {"out": "."},
                         "note": f"{sweep}x stays"}, "paths under the sweep are published relative to it"
    assert publish(tmp_path / "some", "students/b").returncode == 0
    assert sorted(p.name for p in (tmp_path / "some" / "students" / "b" / "s2").iterdir()) == sorted(small)
    assert not (tmp_path / "some" / "teachers").exists()
    assert not (tmp_path / "some" / "students" / "a").exists()
    missing = publish(tmp_path / "none", "students/c")
    assert missing.returncode == 2 and "no directory" in missing.stderr
