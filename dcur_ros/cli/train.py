"""`dcur teach` and `dcur learn`: run a teacher or a student, in-process or over ROS.

In-process, `teach` writes OUT/bag (the teacher's full history, a rosbag2 MCAP bag)
and OUT/config.json, OUT/progress.csv, OUT/test_returns.csv; `learn` reads such a bag
(OUT/bag or the bag directory itself) and writes the same run files to its OUT.
Without `--in-process` the same arguments go to `dcur_ros.launch.ros`, which starts
the nodes that run the very same loops over ROS.
"""

from __future__ import annotations

import argparse
import contextlib
import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from dcur_ros.config import RunConfig, TrainConfig, apply_overrides, default_algo_config, to_dict
from dcur_ros.errors import DcurError
from dcur_ros.evaluation import EpochRecord
from dcur_ros.sim import EVAL_SEED_OFFSET, Simulator
from dcur_ros.transitions import EvaluationResult

BAG_SUBDIR = "bag"
"""Where `dcur teach --in-process` puts the teacher bag inside its --out directory."""


def add_teach_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "teach", help="train a TD3/SAC teacher online and record its history as a bag",
        description="Train a teacher online (SpinningUp loop) and record every transition.",
    )
    parser.add_argument("--in-process", action="store_true",
                        help="run in this process (default: start ROS nodes)")
    parser.add_argument("--env", required=True, help="gymnasium id, e.g. Hopper-v4")
    parser.add_argument("--algo", choices=("td3", "sac"), default="td3")
    _add_common(parser)
    parser.set_defaults(func=cmd_teach)
    return parser


def add_learn_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "learn", help="train a student from a teacher bag under a data curriculum",
        description="Train a TD3/SAC/BCQ student from a teacher's bag with a data curriculum.",
    )
    parser.add_argument("--in-process", action="store_true",
                        help="run in this process (default: start ROS nodes)")
    parser.add_argument("--bag", required=True, type=Path,
                        help="teacher bag directory (or a `dcur teach` output directory)")
    parser.add_argument("--algo", choices=("td3", "sac", "bcq"), default="td3")
    parser.add_argument("--curriculum", required=True,
                        help="data curriculum: add:f=50K, add:p=800K,f=0, scale:c=1.1 or all")
    parser.add_argument("--online", type=float, default=0.0, metavar="X",
                        help="X%% online: one exploring env step every round(100/X) updates (default 0)")
    parser.add_argument("--env", default=None,
                        help="over ROS: the student simulator's env id (default: the bag's)")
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
                        help="override a hyperparameter (repeatable), e.g. --set start_steps=1000")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    parser.add_argument("--prefix", default="/dcur",
                        help="over ROS: topic and service prefix, so several runs can share a domain")


def build_run_config(args: argparse.Namespace) -> RunConfig:
    """The run's configuration: defaults, then --epochs/--seed/--steps-per-epoch, then --set."""
    train: dict[str, Any] = {"epochs": args.epochs, "seed": args.seed}
    if args.steps_per_epoch is not None:
        train["steps_per_epoch"] = args.steps_per_epoch
    cfg = RunConfig(algo_name=args.algo, train=TrainConfig(**train), algo=default_algo_config(args.algo))
    return apply_overrides(cfg, list(args.overrides))


def check_out_dir(out: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise DcurError(f"--out {out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise DcurError(f"--out {out} exists; pass --overwrite to replace it")


def cmd_teach(args: argparse.Namespace) -> int:
    if not args.in_process:
        from dcur_ros.launch.ros import teach_over_ros

        return int(teach_over_ros(args) or 0)
    cfg = build_run_config(args)
    check_out_dir(args.out, args.overwrite)

    from dcur_ros.algos import make_agent
    from dcur_ros.bag.writer import BagWriter
    from dcur_ros.results.checkpoint import POLICY_FILE, save_agent
    from dcur_ros.results.runlog import RunLog
    from dcur_ros.teach import run_teacher

    env, test_env = _make_envs(args.env, cfg.train.seed, cfg.train.max_ep_len)
    spec = env.spec
    agent = make_agent(cfg.algo_name, spec, cfg.algo, cfg.train.seed)
    provenance = {
        "dcur.env_id": spec.env_id,
        "dcur.observation_dim": spec.observation_dim,
        "dcur.action_dim": spec.action_dim,
        "dcur.action_low": list(spec.action_low),
        "dcur.action_high": list(spec.action_high),
        "dcur.seed": cfg.train.seed,
        "dcur.algo": cfg.algo_name,
        "dcur.hyperparameters": json.dumps(to_dict(cfg), sort_keys=True),
        "dcur.producer": "in-process",
    }
    run_config = {"command": "teach", "producer": "in-process", "env_id": spec.env_id,
                  "bag": str(args.out / BAG_SUBDIR), **to_dict(cfg)}
    try:
        with RunLog(args.out, run_config, overwrite=args.overwrite) as runlog, \
                BagWriter(args.out / BAG_SUBDIR, provenance, overwrite=args.overwrite) as bag, \
                _progress(cfg.train.epochs, f"teach {cfg.algo_name} {spec.env_id}") as on_epoch_bar:
            def on_epoch(record: EpochRecord, evaluation: EvaluationResult) -> None:
                runlog.write_epoch(record, evaluation)
                on_epoch_bar(record)

            run_teacher(agent, cfg.train, env, test_env, sink=bag, on_epoch=on_epoch)
        save_agent(args.out / POLICY_FILE, agent, cfg, spec)
    finally:
        env.close()
        test_env.close()
    return 0


def resolve_bag_path(path: Path) -> Path:
    """The bag directory: `path` itself, or `path/bag` for a `dcur teach` output directory."""
    if not (path / "metadata.yaml").exists() and (path / BAG_SUBDIR / "metadata.yaml").exists():
        return path / BAG_SUBDIR
    return path


def cmd_learn(args: argparse.Namespace) -> int:
    if not args.in_process:
        from dcur_ros.launch.ros import learn_over_ros

        return int(learn_over_ros(args) or 0)
    from dcur_ros.curriculum import Curriculum, CurriculumSchedule

    cfg = build_run_config(args)
    curriculum = Curriculum.parse(args.curriculum)
    check_out_dir(args.out, args.overwrite)

    from dcur_ros.algos import make_agent
    from dcur_ros.bag.reader import load_teacher_bag
    from dcur_ros.buffers import TeacherData
    from dcur_ros.learn import InProcessStudentData, check_teacher_data, online_interval, run_student
    from dcur_ros.results.checkpoint import POLICY_FILE, save_agent
    from dcur_ros.results.runlog import RunLog

    if args.online:
        online_interval(args.online)  # reject a bad percentage before loading anything
    bag_path = resolve_bag_path(args.bag)
    bag = load_teacher_bag(bag_path)
    env_id = bag.provenance.get("dcur.env_id")
    if not env_id:
        raise DcurError(f"bag {bag_path} has no dcur.env_id in its provenance")
    env, test_env = _make_envs(str(env_id), cfg.train.seed, cfg.train.max_ep_len)
    try:
        spec = test_env.spec
        teacher = TeacherData.from_arrays(bag.arrays)
        check_teacher_data(teacher, spec)
        schedule = CurriculumSchedule(curriculum, n=teacher.n, start_step=cfg.train.update_after,
                                      refresh_every=cfg.train.update_every)
        agent = make_agent(cfg.algo_name, spec, cfg.algo, cfg.train.seed)
        run_config = {
            "command": "learn", "producer": "in-process", "env_id": spec.env_id,
            "bag": str(bag_path), "teacher_size": teacher.n, "curriculum": curriculum.spec,
            "online_percent": float(args.online), "teacher_provenance": dict(bag.provenance),
            **to_dict(cfg),
        }
        with RunLog(args.out, run_config, overwrite=args.overwrite) as runlog, \
                _progress(cfg.train.epochs, f"learn {cfg.algo_name} {curriculum.spec}") as on_epoch_bar:
            def on_epoch(record: EpochRecord, evaluation: EvaluationResult) -> None:
                runlog.write_epoch(record, evaluation)
                on_epoch_bar(record)

            run_student(agent, cfg.train, InProcessStudentData(teacher, schedule),
                        env if args.online else None, float(args.online), test_env, on_epoch=on_epoch)
        save_agent(args.out / POLICY_FILE, agent, cfg, spec)
    finally:
        env.close()
        test_env.close()
    return 0


def _make_envs(env_id: str, seed: int, max_ep_len: int) -> tuple[Simulator, Simulator]:
    """Training env (seed) and test env (seed + EVAL_SEED_OFFSET), capped at max_ep_len steps."""
    env = Simulator(env_id, seed)
    limit = None
    if max_ep_len < env.spec.max_episode_steps:
        # A shorter cap becomes the env's own time limit, so the bag marks it as truncation.
        env.close()
        limit = max_ep_len
        env = Simulator(env_id, seed, max_episode_steps=limit)
    return env, Simulator(env_id, seed + EVAL_SEED_OFFSET, max_episode_steps=limit)


@contextlib.contextmanager
def _progress(epochs: int, desc: str) -> Iterator[Callable[[EpochRecord], None]]:
    """A tqdm bar over epochs that shows the latest test return; yields its update callback."""
    from tqdm import tqdm

    bar = tqdm(total=epochs, desc=desc, unit="epoch", disable=None)

    def update(record: EpochRecord) -> None:
        bar.set_postfix(test_return=f"{record.test_return_mean:.1f}", refresh=False)
        bar.update(1)

    try:
        yield update
    finally:
        bar.close()
