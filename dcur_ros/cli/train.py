"""`dcur teach` and `dcur learn`: parse the arguments into a run, and execute it.

Over ROS (the default) the nodes start in the run's own namespace, derived from --out
unless --namespace names one, so runs started side by side never see each other.
`--in-process` runs the very same loops in this process.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dcur_ros.config import TrainConfig
from dcur_ros.run import LEARN_ALGOS, TEACH_ALGOS, LearnRun, TeachRun


def add_teach_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "teach", help="train a TD3/SAC teacher online and record its history as a bag",
        description="Train a teacher online (SpinningUp loop) and record every transition to OUT/bag.",
    )
    parser.add_argument("--env", required=True, help="gymnasium id, e.g. Hopper-v5")
    parser.add_argument("--algo", choices=TEACH_ALGOS, default="td3")
    _add_common(parser)
    parser.set_defaults(func=cmd_teach)
    return parser


def add_learn_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "learn", help="train a student from a teacher bag under a data curriculum",
        description="Train a TD3/SAC/BCQ student from a teacher's bag with a data curriculum.",
    )
    parser.add_argument("--bag", required=True, type=Path,
                        help="teacher bag directory (or a `dcur teach` output directory)")
    parser.add_argument("--algo", choices=LEARN_ALGOS, default="td3")
    parser.add_argument("--curriculum", required=True,
                        help="data curriculum: add:f=50K, add:p=800K,f=0, scale:c=1.1 or all")
    parser.add_argument("--online", type=float, default=0.0, metavar="X",
                        help="X%% online: one exploring env step every round(100/X) updates (default 0)")
    parser.add_argument("--env", default=None,
                        help="the student's env id (default: the bag's)")
    _add_common(parser)
    parser.set_defaults(func=cmd_learn)
    return parser


def _add_common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--epochs", type=int, required=True)
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--out", type=Path, required=True, help="run output directory")
    parser.add_argument("--steps-per-epoch", type=int, default=None,
                        help=f"steps per epoch (default {TrainConfig.steps_per_epoch})")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                        help="override a hyperparameter (repeatable), e.g. --set start_steps=1000; "
                             "`dcur config show` lists them")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    parser.add_argument("--in-process", action="store_true",
                        help="run in this process (default: start ROS nodes)")
    ros = parser.add_argument_group("over ROS")
    ros.add_argument("--namespace", default=None,
                     help="ROS namespace of the run's nodes (default: /dcur/<out name>_<random suffix>)")
    ros.add_argument("--print-nodes", action="store_true",
                     help="write the nodes' parameters file and print the command line of every node "
                          "this run would start, without starting them")


def build_teach_run(args: argparse.Namespace) -> TeachRun:
    return TeachRun.create(env_id=args.env, algo=args.algo, epochs=args.epochs, seed=args.seed, out=args.out,
                           steps_per_epoch=args.steps_per_epoch, overrides=args.overrides,
                           ros=not args.in_process, namespace=args.namespace, overwrite=args.overwrite)


def build_learn_run(args: argparse.Namespace) -> LearnRun:
    return LearnRun.create(bag=args.bag, curriculum=args.curriculum, out=args.out, epochs=args.epochs,
                           seed=args.seed, algo=args.algo, online_percent=args.online,
                           steps_per_epoch=args.steps_per_epoch, overrides=args.overrides, env_id=args.env,
                           ros=not args.in_process, namespace=args.namespace, overwrite=args.overwrite)


def cmd_teach(args: argparse.Namespace) -> int:
    run = build_teach_run(args)
    if args.print_nodes and run.ros:
        from dcur_ros.launch.ros import teach_over_ros

        return teach_over_ros(run, print_nodes=True)
    from dcur_ros.launch import execute

    return execute(run)


def cmd_learn(args: argparse.Namespace) -> int:
    run = build_learn_run(args)
    if args.print_nodes and run.ros:
        from dcur_ros.launch.ros import learn_over_ros

        return learn_over_ros(run, print_nodes=True)
    from dcur_ros.launch import execute

    return execute(run)
