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

`dcur data export BAG --format minari|hdf5 --out PATH` writes the bag as a Minari
dataset directory or a D4RL-style HDF5 file; `dcur data import DATASET --out BAG
[--env ENV]` writes a Minari dataset (a directory, or an id in a local data path) or
such an HDF5 file as a dcur bag, in its stored order. Formats: `dcur_ros.datasets`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dcur_ros.appendix.reorder import REORDER_KEYS, reorder
from dcur_ros.bag.reader import load_teacher_bag
from dcur_ros.bag.writer import BagWriter
from dcur_ros.datasets import EXPORT_FORMATS, IMPORT_FORMATS, export_bag, import_dataset
from dcur_ros.errors import DcurError
from dcur_ros.run import BAG_SUBDIR, resolve_bag_path
from dcur_ros.run import prepare_out_dir as check_out_dir


def add_data_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register `dcur data` and its subcommands."""
    parser = subparsers.add_parser(
        "data", help="derive teacher data sets from a bag (reorder), export and import datasets",
        description="Derive new teacher data sets from a teacher bag; export a bag as a Minari dataset or "
                    "a D4RL-style HDF5 file, and import one as a bag.",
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
    _add_export_parser(sub)
    _add_import_parser(sub)
    return parser


def _add_export_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "export", help="write a bag as a Minari dataset or a D4RL-style HDF5 file",
        description="Write the bag's transitions, in the teacher's time order, with its provenance: "
                    "--format minari writes the Minari dataset directory PATH (its name is the dataset id, "
                    "NAME-vN); --format hdf5 writes the HDF5 file PATH with D4RL's keys (observations, "
                    "actions, rewards, next_observations, terminals, timeouts) plus index, episode, step.",
    )
    parser.add_argument("source", type=Path, metavar="BAG",
                        help="bag directory (or a `dcur teach` output directory)")
    parser.add_argument("--format", required=True, choices=EXPORT_FORMATS, dest="fmt")
    parser.add_argument("--out", required=True, type=Path, metavar="PATH",
                        help="Minari dataset directory (e.g. datasets/hopper-td3-v0) or HDF5 file")
    parser.add_argument("--dataset-id", default=None, metavar="ID",
                        help="Minari dataset id, (namespace/)name-vN; PATH must end with it "
                             "(default: PATH's name)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing dataset at PATH")
    parser.set_defaults(func=cmd_export)


def _add_import_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "import", help="write a Minari dataset or a D4RL-style HDF5 file as a bag",
        description="Write DATASET's transitions, in their stored order, as the bag BAG, for "
                    "`dcur learn --bag BAG` with any curriculum. Nothing is downloaded.",
    )
    parser.add_argument("dataset", metavar="DATASET",
                        help="Minari dataset directory, Minari dataset id in a local data path, or HDF5 file")
    parser.add_argument("--out", required=True, type=Path, metavar="BAG", help="bag directory to create")
    parser.add_argument("--env", default=None,
                        help="the data's env id: required when the dataset names none, checked when it does")
    parser.add_argument("--format", default="auto", choices=IMPORT_FORMATS, dest="fmt",
                        help="auto (default): a file is HDF5, a directory or an id is Minari")
    parser.add_argument("--minari-path", type=Path, default=None, metavar="DIR",
                        help="local Minari data path for a dataset id (default: $MINARI_DATASETS_PATH, "
                             "else ~/.minari/datasets)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing bag at BAG")
    parser.set_defaults(func=cmd_import)


def cmd_export(args: argparse.Namespace) -> int:
    """`dcur data export`: see `dcur_ros.datasets`."""
    summary = export_bag(args.source, args.fmt, args.out, dataset_id=args.dataset_id,
                         overwrite=args.overwrite)
    label = f"Minari dataset {summary.dataset_id} at" if args.fmt == "minari" else "HDF5 file"
    print(f"wrote {label} {summary.path}: {summary.transitions} transitions, {summary.episodes} episodes "
          f"({summary.unfinished} unfinished)")
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    """`dcur data import`: see `dcur_ros.datasets`."""
    summary = import_dataset(args.dataset, args.out, fmt=args.fmt, env=args.env, data_path=args.minari_path,
                             overwrite=args.overwrite)
    print(f"wrote bag {summary.path}: {summary.transitions} transitions, {summary.episodes} episodes "
          f"({summary.unfinished} unfinished)")
    return 0


def cmd_reorder(args: argparse.Namespace) -> int:
    """`dcur data reorder`: see the module docstring."""
    reorder_bag(args.source, args.out, args.by, overwrite=args.overwrite)
    return 0


def reorder_bag(source: Path | str, out: Path | str, by: str, overwrite: bool = False) -> Path:
    """Write `out`/bag, the teacher data of `source` reordered `by`; returns the new bag's path."""
    if by not in REORDER_KEYS:
        raise DcurError(f"unknown reorder key {by!r}; choose one of {', '.join(REORDER_KEYS)}")
    source_path = resolve_bag_path(Path(source))
    out = Path(out)
    if (out / BAG_SUBDIR).resolve() == source_path.resolve():
        raise DcurError(f"--out {out} would overwrite the source bag {source_path}")
    check_out_dir(out, overwrite)
    bag = load_teacher_bag(source_path)
    arrays = reorder(bag.arrays.check_from_zero(f"bag {source_path}"), by)
    provenance: dict[str, object] = dict(bag.provenance)
    provenance["dcur.reordered_by"] = by
    provenance["dcur.source_bag"] = str(source_path.resolve())
    target = out / BAG_SUBDIR
    out.mkdir(parents=True, exist_ok=True)
    with BagWriter(target, provenance, overwrite=overwrite) as writer:
        for transition in arrays.transitions():
            writer.write_transition(transition)
        for evaluation in bag.evaluations:
            writer.write_evaluation(evaluation)
    return target
