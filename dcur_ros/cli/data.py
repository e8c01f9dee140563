"""`dcur data`: derive new teacher data sets from a teacher bag.

`dcur data reorder --by reward|episode_return BAG_OR_RUN_DIR --out DIR` writes DIR/bag,
the teacher's transitions in a new order (see `dcur_ros.appendix.reorder`) with new consecutive
indices 0..N-1, so that `dcur learn --bag DIR` (in-process or over ROS) applies its
curriculum to the new order. In the new bag:

* the provenance is the source's plus `dcur.reordered_by` (the key) and
  `dcur.source_bag` (the source bag's absolute path);
* each transition keeps its original `episode` and `step` fields, which therefore
  describe where the tuple was in the teacher's original history, not its new index;
* the episode results are not copied: for `reward` the episodes are no longer
  contiguous runs of indices (and for `episode_return` their numbers would no longer
  count up in index order), so they would not describe the new bag;
* the teacher's evaluation results are copied unchanged (they describe the teacher).
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from pathlib import Path

from dcur_ros.appendix.reorder import REORDER_KEYS, reorder
from dcur_ros.errors import DcurError
from dcur_ros.run import BAG_SUBDIR
from dcur_ros.transitions import Transition, TransitionArrays


def add_data_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register `dcur data` and its subcommands."""
    parser = subparsers.add_parser(
        "data", help="derive teacher data sets from a teacher bag (reorder)",
        description="Derive new teacher data sets from a teacher bag.",
    )
    sub = parser.add_subparsers(dest="data_command", required=True)
    reorder_parser = sub.add_parser(
        "reorder", help="write the teacher data reordered by reward or episode return",
        description="Write OUT/bag: the teacher's transitions ordered by increasing reward or by "
                    "increasing episode return (stable), reindexed 0..N-1, for `dcur learn --bag OUT`.",
    )
    reorder_parser.add_argument("--by", required=True, choices=REORDER_KEYS,
                                help="reward: every tuple by its reward; episode_return: whole episodes "
                                     "by their return")
    reorder_parser.add_argument("source", type=Path, metavar="BAG_OR_RUN_DIR",
                                help="teacher bag directory (or a `dcur teach` output directory)")
    reorder_parser.add_argument("--out", required=True, type=Path, help="output directory (gets OUT/bag)")
    reorder_parser.add_argument("--overwrite", action="store_true", help="replace an existing OUT/bag")
    reorder_parser.set_defaults(func=cmd_reorder)
    return parser


def cmd_reorder(args: argparse.Namespace) -> int:
    """`dcur data reorder`: see the module docstring."""
    reorder_bag(args.source, args.out, args.by, overwrite=args.overwrite)
    return 0


def reorder_bag(source: Path | str, out: Path | str, by: str, overwrite: bool = False) -> Path:
    """Write `out`/bag, the teacher data of `source` reordered `by`; returns the new bag's path."""
    from dcur_ros.bag.reader import load_teacher_bag
    from dcur_ros.bag.writer import BagWriter
    from dcur_ros.run import prepare_out_dir as check_out_dir
    from dcur_ros.run import resolve_bag_path

    if by not in REORDER_KEYS:
        raise DcurError(f"unknown reorder key {by!r}; choose one of {', '.join(REORDER_KEYS)}")
    source_path = resolve_bag_path(Path(source))
    out = Path(out)
    if (out / BAG_SUBDIR).resolve() == source_path.resolve():
        raise DcurError(f"--out {out} would overwrite the source bag {source_path}")
    check_out_dir(out, overwrite)
    bag = load_teacher_bag(source_path)
    if bag.arrays.first_index != 0:
        raise DcurError(f"bag {source_path} starts at index {bag.arrays.first_index}, not 0")
    arrays = reorder(bag.arrays, by)
    provenance: dict[str, object] = dict(bag.provenance)
    provenance["dcur.reordered_by"] = by
    provenance["dcur.source_bag"] = str(source_path.resolve())
    target = out / BAG_SUBDIR
    out.mkdir(parents=True, exist_ok=True)
    with BagWriter(target, provenance, overwrite=overwrite) as writer:
        for transition in _transitions(arrays):
            writer.write_transition(transition)
        for evaluation in bag.evaluations:
            writer.write_evaluation(evaluation)
    return target


def _transitions(arrays: TransitionArrays) -> Iterator[Transition]:
    """The rows of `arrays` as Transitions with indices first_index, first_index + 1, ..."""
    for row in range(len(arrays)):
        yield Transition(
            index=arrays.first_index + row,
            episode=int(arrays.episode[row]),
            step=int(arrays.step[row]),
            observation=arrays.observations[row],
            action=arrays.actions[row],
            reward=float(arrays.rewards[row]),
            next_observation=arrays.next_observations[row],
            terminated=bool(arrays.terminated[row]),
            truncated=bool(arrays.truncated[row]),
        )
