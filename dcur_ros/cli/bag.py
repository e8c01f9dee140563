"""`dcur bag info|verify|recover PATH`.

`add_bag_parser(subparsers)` plugs the commands into the main `dcur` parser; each
sets `func` to a function `(args) -> int`. Bad input raises DcurError (the main CLI
prints `dcur: error: <msg>` and exits 2); a bag that fails verification returns 1.
`python -m dcur_ros.cli.bag ...` runs the commands stand-alone with the same behaviour.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from dcur_ros.bag.reader import open_bag
from dcur_ros.bag.recover import recover_bag
from dcur_ros.bag.verify import verify_bag
from dcur_ros.errors import DcurError


def _show(value: object) -> str:
    return value if isinstance(value, str) else json.dumps(value)


def run_info(path: Path | str, out: TextIO = sys.stdout) -> int:
    """Print topics, counts, index range, duration and provenance of a bag."""
    info = open_bag(path)
    print(f"bag:        {info.path}", file=out)
    print(f"files:      {', '.join(f.name for f in info.storage_files)}", file=out)
    print(f"messages:   {info.message_count}", file=out)
    print(f"duration:   {info.duration_s:.3f} s", file=out)
    if info.first_index is None:
        print("transitions: none", file=out)
    else:
        print(f"transitions: indices {info.first_index}..{info.last_index}", file=out)
    print("topics:", file=out)
    width = max((len(t) for t in info.topics), default=0)
    for topic, t in sorted(info.topics.items()):
        print(f"  {topic:<{width}}  {t.msgtype:<40} {t.count:>10}", file=out)
    print("provenance:", file=out)
    for key, value in sorted(info.provenance.items()):
        print(f"  {key}: {_show(value)}", file=out)
    return 0


def run_verify(path: Path | str, out: TextIO = sys.stdout) -> int:
    """Verify a bag; print the problems; 0 if it is OK, 1 otherwise."""
    report = verify_bag(path)
    counts = ", ".join(f"{topic} {n}" for topic, n in sorted(report.counts.items())) or "no messages"
    for warning in report.warnings:
        print(f"warning: {warning}", file=out)
    if report.ok:
        print(
            f"OK {report.path}: {counts}; transition indices {report.first_index}..{report.last_index}",
            file=out,
        )
        return 0
    print(f"FAILED {report.path}: {len(report.problems)} problem(s) ({counts})", file=out)
    for problem in report.problems:
        print(f"  - {problem}", file=out)
    return 1


def run_recover(path: Path | str, keep_backup: bool = True, out: TextIO = sys.stdout) -> int:
    """Recover a bag whose writer died, then verify it; 0 if the result verifies."""
    report = recover_bag(path, keep_backup=keep_backup)
    for note in report.notes:
        print(f"note: {note}", file=out)
    if not report.needed:
        return 0
    kept = ", ".join(f"{topic} {n}" for topic, n in sorted(report.kept.items()))
    print(f"recovered {report.path}: kept {kept}; last transition index {report.last_index}", file=out)
    print(f"provenance from {report.provenance_source}", file=out)
    for backup in report.backups:
        print(f"original kept as {backup}", file=out)
    return run_verify(path, out=out)


def _cmd_info(args: argparse.Namespace) -> int:
    return run_info(args.path)


def _cmd_verify(args: argparse.Namespace) -> int:
    return run_verify(args.path)


def _cmd_recover(args: argparse.Namespace) -> int:
    return run_recover(args.path, keep_backup=not args.no_backup)


def add_bag_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add `bag {info,verify,recover} PATH` to an argparse subparsers object."""
    bag = subparsers.add_parser("bag", help="inspect, verify and recover dcur bags")
    commands = bag.add_subparsers(dest="bag_command", metavar="{info,verify,recover}")
    commands.required = True

    info = commands.add_parser("info", help="topics, counts, index range, provenance")
    info.add_argument("path", type=Path, help="bag directory")
    info.set_defaults(func=_cmd_info)

    verify = commands.add_parser("verify", help="check a bag end to end (exit 1 on a problem)")
    verify.add_argument("path", type=Path, help="bag directory")
    verify.set_defaults(func=_cmd_verify)

    recover = commands.add_parser("recover", help="rebuild a bag whose writer died")
    recover.add_argument("path", type=Path, help="bag directory")
    recover.add_argument("--no-backup", action="store_true", help="delete *.orig after success")
    recover.set_defaults(func=_cmd_recover)
    return bag


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry point: `python -m dcur_ros.cli.bag bag info PATH`."""
    parser = argparse.ArgumentParser(prog="dcur")
    add_bag_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except DcurError as exc:
        print(f"dcur: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
