"""`dcur teach` and `dcur learn` over ROS: the nodes as separate processes.

The launcher starts the nodes under the `Supervisor`, shows progress from the run's
progress.csv, and ends with a summary. It never imports rclpy itself.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from dcur_ros.cli.train import BAG_SUBDIR, build_run_config, check_out_dir
from dcur_ros.config import to_dict
from dcur_ros.errors import DcurError, NodeDied
from dcur_ros.launch.supervisor import NodeSpec, Supervisor, dcur_node_argv
from dcur_ros.sim import make_env


class ProgressWatcher:
    """Follows a run's progress.csv and shows epoch, steps/s and the latest test return."""

    def __init__(self, progress_csv: Path, epochs: int, desc: str) -> None:
        from tqdm import tqdm

        self.path = progress_csv
        self.bar = tqdm(total=epochs, desc=desc, unit="epoch", disable=None)
        self.rows_seen = 0
        self.start = time.monotonic()
        self.last_row: dict[str, str] = {}

    def poll(self) -> None:
        if not self.path.exists():
            return
        lines = self.path.read_text().splitlines()
        if len(lines) < 2:
            return
        header = lines[0].split(",")
        complete = [line for line in lines[1:] if line.count(",") == len(header) - 1]
        for line in complete[self.rows_seen:]:
            self.last_row = dict(zip(header, line.split(","), strict=True))
            elapsed = max(time.monotonic() - self.start, 1e-9)
            steps = float(self.last_row.get("env_steps") or 0)
            grads = float(self.last_row.get("gradient_steps") or 0)
            self.bar.set_postfix(
                test_return=f"{float(self.last_row['test_return_mean']):.1f}",
                env_steps_s=f"{steps / elapsed:.0f}",
                grad_steps_s=f"{grads / elapsed:.0f}",
                refresh=False,
            )
            self.bar.update(1)
        self.rows_seen = len(complete)

    def close(self) -> None:
        self.poll()
        self.bar.close()


def supervise(supervisor: Supervisor, watcher: ProgressWatcher, command: str, where: str) -> bool:
    """Run the nodes with progress shown; False if interrupted (Ctrl-C), NodeDied on a failure."""
    try:
        supervisor.run(on_poll=watcher.poll)
    except NodeDied as exc:
        raise NodeDied(f"{exc}; {where}") from None
    except KeyboardInterrupt:
        print(f"dcur {command}: interrupted; nodes stopped; {where}")
        return False
    finally:
        watcher.close()
    return True


def _max_episode_steps(env_id: str, max_ep_len: int) -> int:
    env = make_env(env_id)
    try:
        limit = env.spec.max_episode_steps if env.spec and env.spec.max_episode_steps else max_ep_len
    finally:
        env.close()
    return max_ep_len if max_ep_len < limit else 0


def teach_over_ros(args: argparse.Namespace) -> int:
    """Simulator, teacher and logger as three processes; the bag goes to OUT/bag."""
    cfg = build_run_config(args)
    out: Path = args.out
    check_out_dir(out, args.overwrite)
    out.mkdir(parents=True, exist_ok=True)
    bag_path = out / BAG_SUBDIR
    logs = out / "logs"
    provenance = {
        "dcur.algo": cfg.algo_name,
        "dcur.seed": cfg.train.seed,
        "dcur.hyperparameters": json.dumps(to_dict(cfg), sort_keys=True),
        "dcur.producer": "ros",
    }
    max_steps = _max_episode_steps(args.env, cfg.train.max_ep_len)
    prefix = getattr(args, "prefix", None) or "/dcur"
    teacher_options = [
        "--algo", cfg.algo_name, "--epochs", str(cfg.train.epochs), "--seed", str(cfg.train.seed),
        "--out", str(out), "--wait-for-logger", "--prefix", prefix,
    ]
    if args.steps_per_epoch is not None:
        teacher_options += ["--steps-per-epoch", str(args.steps_per_epoch)]
    for override in args.overrides:
        teacher_options += ["--set", override]
    nodes = [
        NodeSpec("simulator", dcur_node_argv(
            "simulator", "--env", args.env, "--seed", str(cfg.train.seed),
            "--max-episode-steps", str(max_steps), "--prefix", prefix), log_path=logs / "simulator.log"),
        NodeSpec("logger", dcur_node_argv(
            "logger", "--out", str(bag_path), "--provenance", json.dumps(provenance), "--prefix", prefix,
            *(["--overwrite"] if args.overwrite else [])), log_path=logs / "logger.log"),
        NodeSpec("teacher", dcur_node_argv("teacher", *teacher_options), main=True,
                 log_path=logs / "teacher.log"),
    ]
    watcher = ProgressWatcher(out / "progress.csv", cfg.train.epochs,
                              f"teach {cfg.algo_name} {args.env} (ROS)")
    supervisor = Supervisor(nodes)
    if not supervise(supervisor, watcher, "teach", f"the bag so far is in {bag_path} (logs in {logs})"):
        return 130
    if supervisor.exit_codes.get("logger") != 0:
        raise DcurError(f"logger did not close {bag_path} cleanly "
                        f"(exit code {supervisor.exit_codes.get('logger')}); see {logs / 'logger.log'}")
    _print_teach_summary(out, bag_path, watcher)
    return 0


def _print_teach_summary(out: Path, bag_path: Path, watcher: ProgressWatcher) -> None:
    from dcur_ros.bag.reader import open_bag

    info = open_bag(bag_path)
    row = watcher.last_row
    elapsed = time.monotonic() - watcher.start
    print(f"teacher done in {elapsed:.0f} s: {row.get('epoch', '?')} epochs, "
          f"{row.get('env_steps', '?')} env steps, final test return "
          f"{float(row.get('test_return_mean', 'nan')):.1f}")
    count = 0 if info.first_index is None else info.last_index - info.first_index + 1
    print(f"bag: {bag_path} ({count} transitions)")
    print(f"run: {out} (progress.csv, test_returns.csv, config.json)")


def learn_over_ros(args: argparse.Namespace) -> int:
    """Player, student and the student's own simulator as separate processes."""
    from dcur_ros.bag.reader import open_bag
    from dcur_ros.cli.train import resolve_bag_path
    from dcur_ros.curriculum import Curriculum
    from dcur_ros.learn import online_interval

    cfg = build_run_config(args)
    curriculum = Curriculum.parse(args.curriculum)
    if cfg.train.time_shaping_alpha > 0:
        raise DcurError("time-predictor shaping trains on the whole teacher data before the first "
                        "update, which the curriculum-gated player never releases; use --in-process")
    if args.online:
        online_interval(args.online)
    out: Path = args.out
    check_out_dir(out, args.overwrite)
    bag_path = resolve_bag_path(args.bag)
    info = open_bag(bag_path)
    env_id = getattr(args, "env", None) or info.provenance.get("dcur.env_id")
    if not env_id:
        raise DcurError(f"bag {bag_path} has no dcur.env_id in its provenance; pass --env")
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    prefix = getattr(args, "prefix", None) or "/dcur"
    student_sim_prefix = f"{prefix.rstrip('/')}/student"
    max_steps = _max_episode_steps(str(env_id), cfg.train.max_ep_len)
    student_options = [
        "--algo", cfg.algo_name, "--curriculum", curriculum.spec, "--online", str(args.online),
        "--epochs", str(cfg.train.epochs), "--seed", str(cfg.train.seed), "--out", str(out),
        "--prefix", prefix, "--sim-prefix", student_sim_prefix, "--bag", str(bag_path),
    ]
    if args.steps_per_epoch is not None:
        student_options += ["--steps-per-epoch", str(args.steps_per_epoch)]
    for override in args.overrides:
        student_options += ["--set", override]
    nodes = [
        NodeSpec("player", dcur_node_argv(
            "player", "--bag", str(bag_path), "--curriculum", curriculum.spec,
            "--start-step", str(cfg.train.update_after), "--refresh-every", str(cfg.train.update_every),
            "--prefix", prefix),
            log_path=logs / "player.log"),
        NodeSpec("simulator", dcur_node_argv(
            "simulator", "--env", str(env_id), "--seed", str(cfg.train.seed),
            "--max-episode-steps", str(max_steps), "--prefix", student_sim_prefix),
            log_path=logs / "simulator.log"),
        NodeSpec("student", dcur_node_argv("student", *student_options), main=True,
                 log_path=logs / "student.log"),
    ]
    watcher = ProgressWatcher(out / "progress.csv", cfg.train.epochs,
                              f"learn {cfg.algo_name} {curriculum.spec} (ROS)")
    if not supervise(Supervisor(nodes), watcher, "learn",
                     f"progress so far in {out / 'progress.csv'} (logs in {logs})"):
        return 130
    row = watcher.last_row
    print(f"student done in {time.monotonic() - watcher.start:.0f} s: {row.get('epoch', '?')} epochs, "
          f"final test return {float(row.get('test_return_mean', 'nan')):.1f}, "
          f"window [{row.get('window_low')}, {row.get('window_high')})")
    print(f"run: {out} (progress.csv, test_returns.csv, config.json)")
    return 0
