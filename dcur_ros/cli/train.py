"""`dcur teach` and `dcur learn`: parse the arguments into a run, and execute it.

Over ROS (the default) the nodes start in the run's own namespace, derived from --out
unless --namespace names one, so runs started side by side never see each other.
`--in-process` runs the very same loops in this process.

`--resume OUT` continues the run in OUT from its last checkpoint (written every
`--checkpoint-every` epochs): the run is read from OUT/config.json, so no other run
option is given with it. A cohort's directory (OUT/cohort.json) resumes the whole
cohort from OUT/checkpoint, in-process or over ROS as it was trained.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from dcur_ros.config import TrainConfig
from dcur_ros.errors import DcurError
from dcur_ros.evaluation.scheduler import EVALUATION_MODES
from dcur_ros.grid import parse_seeds, split_curricula
from dcur_ros.launch import execute
from dcur_ros.results.runlog import read_config
from dcur_ros.results.student_checkpoint import COHORT_FILE
from dcur_ros.run import (
    BAG_SUBDIR,
    INTRUDER_POLICIES,
    LEARN_ALGOS,
    TEACH_ALGOS,
    LearnCohort,
    LearnRun,
    TeachRun,
    run_from_dict,
)

RUN_REQUIRED = {"teach": ("env", "epochs", "seed", "out"),
                "learn": ("bag", "curriculum", "epochs", "seed", "out")}
"""Options a new run needs (a resumed one reads them from OUT/config.json)."""
DEFAULT_CHECKPOINT_EVERY = 1


def add_teach_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "teach", help="train a TD3/SAC teacher online and record its history as a bag",
        description="Train a teacher online (SpinningUp loop) and record every transition to OUT/bag.",
    )
    parser.add_argument("--env", help="gymnasium id, e.g. Hopper-v5 (required, unless --robot)")
    parser.add_argument("--robot", metavar="SPEC", default=None,
                        help="a robot spec (TOML; docs/robots.md): learn on that robot's standard ROS topics "
                             "instead of a gymnasium env (over ROS)")
    parser.add_argument("--algo", choices=TEACH_ALGOS, default="td3")
    _add_common(parser)
    bag = parser.add_argument_group("the bag")
    bag.add_argument("--compression", choices=("none", "zstd"), default="none",
                     help="MCAP chunk compression of the bag (default none)")
    bag.add_argument("--max-bag-size", type=int, default=0, metavar="BYTES",
                     help="split the bag into files of at most BYTES bytes (default 0: one file)")
    live = parser.add_argument_group(
        "live students", "students that follow this teacher as it records (docs/live.md): they start beside "
        "it, learn what they would from its finished bag, and end after it")
    live.add_argument("--students", default=None, metavar="CURRICULA",
                      help="their curricula, comma-separated (scale:c<=1 or add:p=...,f=0: none that looks "
                           "ahead); they get the teacher's epochs, steps per epoch and --set overrides")
    live.add_argument("--student-seeds", default="90", metavar="SEEDS",
                      help="their seeds: 90-94, 90,91 (default 90); each (curriculum, seed) is a member of "
                           "one cohort")
    live.add_argument("--student-algo", choices=LEARN_ALGOS, default="td3")
    live.add_argument("--students-out", type=Path, default=None, metavar="DIR",
                      help="the students' cohort directory (default OUT/students)")
    parser.add_argument("--step-by-step", action="store_true",
                        help="over ROS, one sim/step call per step (as for a driver without sim/act) "
                             "instead of one sim/act call per segment between two updates; same results")
    parser.set_defaults(func=cmd_teach)
    return parser


def add_learn_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "learn", help="train a student from a teacher bag under a data curriculum",
        description="Train a TD3/SAC/BCQ student from a teacher's bag with a data curriculum.",
    )
    parser.add_argument("--bag", type=Path,
                        help="teacher bag directory (or a `dcur teach` output directory) (required)")
    parser.add_argument("--algo", choices=LEARN_ALGOS, default="td3")
    parser.add_argument("--curriculum",
                        help="data curriculum: add:f=50K, add:p=800K,f=0, scale:c=1.1 or all (required)")
    parser.add_argument("--online-percent", "--online", type=float, default=0.0, metavar="X",
                        help="X%% online: one exploring env step every round(100/X) updates (default 0)")
    parser.add_argument("--env", default=None,
                        help="the student's env id (default: the bag's)")
    live = parser.add_argument_group(
        "live students", "learn from a teacher that is still running, as its logger records (docs/live.md); "
        "the results equal those from its finished bag; curricula that look ahead (all, add:f>0, scale:c>1) "
        "cannot follow")
    live.add_argument("--follow", default=None, metavar="TEACHER",
                      help="a running `dcur teach` run directory (its config.json names its namespace, "
                           "environment and bag), or its ROS namespace (then also give --env, and --bag "
                           "where "
                           "that teacher records its bag)")
    live.add_argument("--follow-timeout", type=float, default=None, metavar="S",
                      help="seconds to wait for the teacher to record more before giving up "
                           f"(default {LearnRun.follow_timeout:g}; 0: forever)")
    _add_common(parser)
    cohort = parser.add_argument_group(
        "cohorts", "several curricula (--curriculum all,scale:c=1.1) or seeds (--seeds 90-94) train every "
        "(curriculum, seed) as one cohort in one process, each member in OUT/<curriculum>_s<seed>")
    cohort.add_argument("--seeds", default=None, metavar="SEEDS",
                        help="seeds instead of --seed: 90-94, 90,91 or 90-92,95")
    cohort.add_argument("--device", default="cpu", metavar="DEVICE",
                        help="where the students' networks live: cpu (default), cuda or auto "
                             "(cuda when a GPU is visible)")
    parser.set_defaults(func=cmd_learn)
    return parser


def _add_common(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--epochs", type=int, help="(required)")
    parser.add_argument("--seed", type=int, help="(required)")
    parser.add_argument("--out", type=Path, help="run output directory (required)")
    parser.add_argument("--resume", type=Path, metavar="OUT", default=None,
                        help="continue the run in OUT from its last checkpoint (the run is read from "
                             "OUT/config.json; give no other run option)")
    parser.add_argument("--checkpoint-every", type=int, default=None, metavar="K",
                        help="checkpoint every K epochs and after the last, for --resume "
                             f"(default {DEFAULT_CHECKPOINT_EVERY}; 0: never)")
    parser.add_argument("--steps-per-epoch", type=int, default=None,
                        help=f"steps per epoch (default {TrainConfig.steps_per_epoch})")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                        help="override a hyperparameter (repeatable), e.g. --set start_steps=1000; "
                             "`dcur config show` lists them")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    parser.add_argument("--in-process", action="store_true",
                        help="run in this process (default: start ROS nodes)")
    parser.add_argument("--no-tensorboard", action="store_true",
                        help="do not write TensorBoard scalars to OUT/tensorboard/ (default: write them)")
    parser.add_argument("--evaluation", choices=EVALUATION_MODES, default=None,
                        help="when the test episodes run: inline (default; at each epoch's end), concurrent "
                             "(on a thread beside the next epoch's training) or auto (concurrent when this "
                             "process may use 2 cores); the results are identical (--resume: the run's)")
    ros = parser.add_argument_group("over ROS")
    ros.add_argument("--namespace", default=None,
                     help="ROS namespace of the run's nodes (default: /dcur/<out name>_<random suffix>)")
    ros.add_argument("--intruders", choices=INTRUDER_POLICIES, default="fail",
                     help="what every node does with a request or reply without the run's token: fail "
                          "(default; the run stops, naming the service) or warn (it is refused and logged; "
                          "docs/reliability.md); not recorded, so --resume may choose "
                          "anew")
    ros.add_argument("--print-nodes", action="store_true",
                     help="write the nodes' parameters file and print the command line of every node "
                          "this run would start, without starting them")
    ros.add_argument("--write-launch", type=Path, default=None, metavar="FILE",
                     help="write a ROS 2 XML launch file of the nodes this run would start (FILE, with their "
                          "parameters files beside it; docs/ROS.md), without starting them")


def _check_new_run(args: argparse.Namespace, command: str) -> None:
    given_elsewhere = {"env"} if getattr(args, "robot", None) else set()
    missing = [f"--{name.replace('_', '-')}" for name in RUN_REQUIRED[command]
               if getattr(args, name) is None and name not in given_elsewhere]
    if missing:
        raise DcurError(f"the following arguments are required: {', '.join(missing)} (or --resume OUT)")


def resumed_run(args: argparse.Namespace, command: str) -> TeachRun | LearnRun | LearnCohort:
    """The run in OUT/config.json (a cohort: OUT/cohort.json), to continue from its last checkpoint."""
    options = (*RUN_REQUIRED[command], "checkpoint_every", "seeds")
    given = [f"--{name.replace('_', '-')}" for name in options if getattr(args, name, None) is not None]
    if given or args.overrides:
        recorded = "config.json or cohort.json" if command == "learn" else "config.json"
        raise DcurError(f"--resume reads the run from {args.resume} ({recorded}); do not also give "
                        f"{', '.join(given) or '--set'}")
    out = Path(args.resume)
    if command == "learn" and not (out / "config.json").is_file() and (out / COHORT_FILE).is_file():
        return _resumed_cohort(args, out)
    if not (out / "config.json").is_file():
        raise DcurError(f"--resume {out}: no config.json there; it is not a run directory"
                        + (" (nor a cohort's: no cohort.json)" if command == "learn" else ""))
    document = read_config(out)
    if command == "learn" and isinstance(document.get("cohort"), dict):
        cohort_out = document["cohort"].get("out")
        raise DcurError(f"--resume {out}: it was trained in the cohort in {cohort_out}, which holds the "
                        f"checkpoint; resume the whole cohort: dcur learn --resume {cohort_out}")
    run = run_from_dict(document)
    if run.command != command:
        raise DcurError(f"--resume {out} is a `dcur {run.command}` run, not a `dcur {command}` run")
    # Where the test episodes run, or how steps cross ROS, changes no result: a resumed run may choose anew.
    run = run.replace(out=out, resume=True, evaluation=args.evaluation or run.evaluation,
                      intruders=args.intruders)
    if getattr(args, "step_by_step", False):
        run = run.replace(step_by_step=True)
    return run


def _resumed_cohort(args: argparse.Namespace, out: Path) -> LearnCohort:
    """The cohort recorded in OUT/cohort.json, its members' directories taken relative to OUT."""
    import json

    if args.evaluation not in (None, "inline"):
        raise DcurError("a cohort tests its members inline; --evaluation applies to single runs")
    try:
        cohort = LearnCohort.from_dict(json.loads((out / COHORT_FILE).read_text()))
    except (OSError, ValueError) as exc:
        raise DcurError(f"--resume {out}: cannot read {out / COHORT_FILE}: {exc}") from None
    recorded = cohort.out
    # The members live in the cohort's directory (as `LearnCohort.create` puts them): follow it
    # there, wherever it was started from or moved to.
    members = tuple(m.replace(out=out / m.out.relative_to(recorded)) if m.out.is_relative_to(recorded) else m
                    for m in cohort.members)
    return cohort.replace(out=out, members=members, resume=True, intruders=args.intruders)


def build_teach_run(args: argparse.Namespace) -> TeachRun:
    if args.resume is not None:
        return resumed_run(args, "teach")
    _check_new_run(args, "teach")
    return TeachRun.create(env_id=args.env, algo=args.algo, epochs=args.epochs, seed=args.seed, out=args.out,
                           steps_per_epoch=args.steps_per_epoch, overrides=args.overrides,
                           ros=not args.in_process, namespace=args.namespace, overwrite=args.overwrite,
                           tensorboard=not args.no_tensorboard, checkpoint_every=_checkpoint_every(args),
                           compression=args.compression, max_bag_size=args.max_bag_size,
                           evaluation=args.evaluation or "inline", step_by_step=args.step_by_step,
                           intruders=args.intruders, robot=args.robot or "")


def build_learn_run(args: argparse.Namespace) -> LearnRun | LearnCohort:
    """One curriculum and one seed on the CPU: a LearnRun, as always; more: a LearnCohort."""
    if args.resume is not None:
        return resumed_run(args, "learn")
    seeds = None
    if getattr(args, "seeds", None) is not None:
        if args.seed is not None:
            raise DcurError("give --seed or --seeds, not both")
        seeds = parse_seeds(args.seeds)
        args.seed = seeds[0]
    follow = _follow_arguments(args)
    _check_new_run(args, "learn")
    curricula = split_curricula(args.curriculum)
    device = getattr(args, "device", "cpu")
    if (seeds is None or len(seeds) == 1) and len(curricula) == 1 and device == "cpu":
        args.curriculum = curricula[0]
        return _single_learn_run(args, follow)
    if args.evaluation not in (None, "inline"):
        raise DcurError("a cohort tests its members inline; --evaluation applies to single runs")
    return LearnCohort.create(bag=args.bag, curricula=curricula, seeds=seeds or (args.seed,), out=args.out,
                              epochs=args.epochs, algo=args.algo, online_percent=args.online_percent,
                              steps_per_epoch=args.steps_per_epoch, overrides=args.overrides, env_id=args.env,
                              ros=not args.in_process, namespace=args.namespace, overwrite=args.overwrite,
                              device=device, tensorboard=not args.no_tensorboard,
                              checkpoint_every=_checkpoint_every(args), intruders=args.intruders, **follow)


def _follow_arguments(args: argparse.Namespace) -> dict[str, Any]:
    """--follow TEACHER as the run's fields (follow, follow_timeout), with --bag (and --env) filled in."""
    if args.follow is None:
        if args.follow_timeout is not None:
            raise DcurError("--follow-timeout applies with --follow")
        return {}
    timeout = {} if args.follow_timeout is None else {"follow_timeout": args.follow_timeout}
    if args.follow.startswith("/") and not Path(args.follow).is_dir():
        if args.bag is None or args.env is None:
            raise DcurError(f"--follow {args.follow} (a namespace) needs --env and --bag (where that teacher "
                            "records its bag); or follow its run directory")
        return {"follow": args.follow, **timeout}
    teacher = Path(args.follow)
    if not (teacher / "config.json").is_file():
        raise DcurError(f"--follow {teacher}: no config.json there (yet); give a `dcur teach` run directory "
                        "once its teacher has started, or its ROS namespace")
    document = read_config(teacher)
    if document.get("command") != "teach" or not document.get("ros", False) or not document.get("namespace"):
        raise DcurError(f"--follow {teacher}: not a teacher over ROS (a teach run in-process has no logger "
                        "to "
                        "follow); learn from its bag once it has finished")
    if args.bag is not None:
        raise DcurError(f"--follow {teacher} names the teacher's bag; do not also give --bag")
    args.bag = teacher / BAG_SUBDIR
    return {"follow": str(document["namespace"]), **timeout}


def _single_learn_run(args: argparse.Namespace, follow: dict[str, Any]) -> LearnRun:
    return LearnRun.create(bag=args.bag, curriculum=args.curriculum, out=args.out, epochs=args.epochs,
                           seed=args.seed, algo=args.algo, online_percent=args.online_percent,
                           steps_per_epoch=args.steps_per_epoch, overrides=args.overrides, env_id=args.env,
                           ros=not args.in_process, namespace=args.namespace, overwrite=args.overwrite,
                           tensorboard=not args.no_tensorboard, checkpoint_every=_checkpoint_every(args),
                           evaluation=args.evaluation or "inline", intruders=args.intruders, **follow)


def _checkpoint_every(args: argparse.Namespace) -> int:
    return DEFAULT_CHECKPOINT_EVERY if args.checkpoint_every is None else args.checkpoint_every


def _planning_only(args: argparse.Namespace, ros: bool) -> bool:
    """True for --print-nodes or --write-launch over ROS: the nodes are described, not started."""
    if args.write_launch is not None and not ros:
        raise DcurError("--write-launch describes the nodes of a run over ROS; drop --in-process")
    return ros and (args.print_nodes or args.write_launch is not None)


def build_live_students(args: argparse.Namespace, teacher: TeachRun) -> LearnCohort | None:
    """--students: the cohort that follows `teacher`, or None without them."""
    if args.students is None:
        for name in ("student_algo", "students_out"):
            if getattr(args, name) not in (None, "td3"):
                raise DcurError(f"--{name.replace('_', '-')} applies with --students")
        return None
    if not teacher.ros:
        raise DcurError("--students follow a teacher over ROS; drop --in-process")
    if teacher.robot:
        raise DcurError("--students beside a robot teacher: start them with `dcur learn --follow OUT "
                        "--env ...`, naming the environment they test in")
    if args.resume is not None:
        raise DcurError("--resume continues the teacher alone; resume its students with `dcur learn --resume "
                        "DIR`")
    train = teacher.config.train
    return LearnCohort.create(
        bag=teacher.bag_path, curricula=split_curricula(args.students), seeds=parse_seeds(args.student_seeds),
        out=args.students_out or teacher.out / "students", epochs=train.epochs, algo=args.student_algo,
        steps_per_epoch=train.steps_per_epoch, overrides=args.overrides, overwrite=args.overwrite,
        tensorboard=not args.no_tensorboard, checkpoint_every=_checkpoint_every(args),
        intruders=args.intruders, follow=teacher.namespace)


def cmd_teach(args: argparse.Namespace) -> int:
    run = build_teach_run(args)
    students = build_live_students(args, run)
    if students is not None:
        from dcur_ros.launch.ros import teach_over_ros

        return teach_over_ros(run, print_nodes=args.print_nodes, write_launch=args.write_launch,
                              students=students)
    if _planning_only(args, run.ros):
        from dcur_ros.launch.ros import teach_over_ros  # loaded when used: `dcur --help` stays fast

        return teach_over_ros(run, print_nodes=args.print_nodes, write_launch=args.write_launch)

    return execute(run)


def cmd_learn(args: argparse.Namespace) -> int:
    run = build_learn_run(args)
    if _planning_only(args, run.ros):
        from dcur_ros.launch.ros import learn_over_ros  # only when used, as in cmd_teach

        return learn_over_ros(run, print_nodes=args.print_nodes, write_launch=args.write_launch)

    return execute(run)
