#!/usr/bin/env python3
"""Compare a rerun's progress.csv (all but wall_time) and test_returns.csv with a published run's."""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

IGNORED_COLUMNS = ("wall_time",)


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def _by_epoch(rows: list[dict[str, str]]) -> dict[int, list[dict[str, str]]]:
    epochs: dict[int, list[dict[str, str]]] = {}
    for row in rows:
        epochs.setdefault(int(row["epoch"]), []).append(
            {key: value for key, value in row.items() if key not in IGNORED_COLUMNS})
    return epochs


def compare(published: Path, rerun: Path) -> tuple[int, list[str]]:
    """Epochs that both runs reached and equal exactly, and every difference found in them."""
    differences: list[str] = []
    compared = 0
    for name in ("progress.csv", "test_returns.csv"):
        theirs, ours = _by_epoch(_rows(published / name)), _by_epoch(_rows(rerun / name))
        common = sorted(set(theirs) & set(ours))
        compared = len(common) if name == "progress.csv" else min(compared, len(common))
        for epoch in common:
            if theirs[epoch] != ours[epoch]:
                differences.append(f"{name}: epoch {epoch} differs")
    return compared, differences


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("published", type=Path, help="the published run's directory")
    parser.add_argument("rerun", type=Path, help="the rerun's directory")
    args = parser.parse_args(argv)
    for run in (args.published, args.rerun):
        for name in ("progress.csv", "test_returns.csv"):
            if not (run / name).is_file():
                print(f"error: {run / name} does not exist", file=sys.stderr)
                return 2
    compared, differences = compare(args.published, args.rerun)
    for line in differences:
        print(line)
    verdict = "equal" if not differences else f"{len(differences)} differences"
    print(f"{compared} epochs reached by both: {verdict} (progress.csv without wall_time, test_returns.csv)")
    return 1 if differences else 0


if __name__ == "__main__":
    sys.exit(main())
