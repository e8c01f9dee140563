"""Runs over ROS: every node its own process, in the run's own namespace.

`teach_nodes(run)` and `learn_nodes(run)` say which nodes a run starts and with which
parameters: they write the run's parameters file (OUT/ros/params.yaml) and give each
node's command line, `python -m dcur_nodes.NAME --ros-args -r __ns:=NS --params-file
FILE`. `teach_over_ros` and `learn_over_ros` start them under the `Supervisor`, show
progress from the run's progress.csv and end with a summary. Nothing here imports rclpy.
"""

from __future__ import annotations

import json
import shlex
import time
from pathlib import Path

from dcur_ros.errors import DcurError, NodeDied
from dcur_ros.launch.nodes import hyperparameter_values, node_command, write_parameters_file
from dcur_ros.launch.supervisor import NodeSpec, Supervisor
from dcur_ros.run import LearnRun, TeachRun, prepare_out_dir, teacher_provenance
from dcur_ros.sim import make_env

PARAMETERS_FILE = Path("ros") / "params.yaml"
"""Inside a run directory: the parameters of every node of the run."""
LOGS_DIR = "logs"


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


def max_episode_steps(env_id: str, max_ep_len: int) -> int:
    """The simulator's max_episode_steps parameter: max_ep_len when it cuts episodes shorter, else 0."""
    env = make_env(env_id)
    try:
        limit = env.spec.max_episode_steps if env.spec and env.spec.max_episode_steps else max_ep_len
    finally:
        env.close()
    return max_ep_len if max_ep_len < limit else 0


def _require_namespace(run: TeachRun | LearnRun) -> str:
    if not run.ros or not run.namespace:
        raise DcurError("a run over ROS needs a namespace; build it with TeachRun.create / LearnRun.create")
    return run.namespace


def teach_nodes(run: TeachRun) -> list[NodeSpec]:
    """Simulator, logger and teacher of `run`; writes their parameters to OUT/ros/params.yaml."""
    namespace = _require_namespace(run)
    train = run.config.train
    params = {
        "simulator": {"env_id": run.env_id, "seed": run.seed,
                      "max_episode_steps": max_episode_steps(run.env_id, train.max_ep_len)},
        "logger": {"out": str(run.bag_path.resolve()), "provenance": json.dumps(teacher_provenance(run)),
                   "overwrite": run.overwrite},
        # The launcher has prepared the run directory, so the teacher writes its files into it.
        "teacher": {"algo": run.algo, "env_id": run.env_id, "out": str(run.out.resolve()), "overwrite": True,
                    "wait_for_logger": True, **hyperparameter_values(run.config)},
    }
    params_file = write_parameters_file(run.out / PARAMETERS_FILE, params)
    logs = run.out / LOGS_DIR
    return [
        NodeSpec("simulator", node_command("simulator", namespace, params_file),
                 log_path=logs / "simulator.log"),
        NodeSpec("logger", node_command("logger", namespace, params_file), log_path=logs / "logger.log"),
        NodeSpec("teacher", node_command("teacher", namespace, params_file), main=True,
                 log_path=logs / "teacher.log"),
    ]


def learn_nodes(run: LearnRun, env_id: str) -> list[NodeSpec]:
    """Player, the student's own simulator and the student; parameters to OUT/ros/params.yaml."""
    namespace = _require_namespace(run)
    train = run.config.train
    params = {
        "player": {"bag": str(run.bag.resolve()), "curriculum": run.curriculum.spec,
                   "start_step": train.update_after, "refresh_every": train.update_every},
        "simulator": {"env_id": env_id, "seed": run.seed,
                      "max_episode_steps": max_episode_steps(env_id, train.max_ep_len)},
        "student": {"algo": run.algo, "curriculum": run.curriculum.spec, "online": run.online_percent,
                    "out": str(run.out.resolve()), "overwrite": True, "bag": str(run.bag.resolve()),
                    **hyperparameter_values(run.config)},
    }
    params_file = write_parameters_file(run.out / PARAMETERS_FILE, params)
    logs = run.out / LOGS_DIR
    return [
        NodeSpec("player", node_command("player", namespace, params_file), log_path=logs / "player.log"),
        NodeSpec("simulator", node_command("simulator", namespace, params_file),
                 log_path=logs / "simulator.log"),
        NodeSpec("student", node_command("student", namespace, params_file), main=True,
                 log_path=logs / "student.log"),
    ]


def format_nodes(nodes: list[NodeSpec]) -> str:
    """The exact command line of every node, one per line, for a robot's own launch system."""
    return "\n".join(shlex.join(node.argv) for node in nodes)


def teach_over_ros(run: TeachRun, print_nodes: bool = False) -> int:
    """Simulator, teacher and logger as three processes; the bag goes to OUT/bag."""
    prepare_out_dir(run.out, run.overwrite)
    run.out.mkdir(parents=True, exist_ok=True)
    nodes = teach_nodes(run)
    if print_nodes:
        print(format_nodes(nodes))
        return 0
    logs = run.out / LOGS_DIR
    print(f"dcur teach: namespace {run.namespace}; run directory {run.out}", flush=True)
    watcher = ProgressWatcher(run.out / "progress.csv", run.config.train.epochs,
                              f"teach {run.algo} {run.env_id} (ROS)")
    supervisor = Supervisor(nodes)
    if not supervise(supervisor, watcher, "teach", f"the bag so far is in {run.bag_path} (logs in {logs})"):
        return 130
    if supervisor.exit_codes.get("logger") != 0:
        raise DcurError(f"logger did not close {run.bag_path} cleanly "
                        f"(exit code {supervisor.exit_codes.get('logger')}); see {logs / 'logger.log'}")
    _print_teach_summary(run, watcher)
    return 0


def _print_teach_summary(run: TeachRun, watcher: ProgressWatcher) -> None:
    from dcur_ros.bag.reader import open_bag

    info = open_bag(run.bag_path)
    row = watcher.last_row
    elapsed = time.monotonic() - watcher.start
    print(f"teacher done in {elapsed:.0f} s: {row.get('epoch', '?')} epochs, "
          f"{row.get('env_steps', '?')} env steps, final test return "
          f"{float(row.get('test_return_mean', 'nan')):.1f}")
    count = 0 if info.first_index is None else info.last_index - info.first_index + 1
    print(f"bag: {run.bag_path} ({count} transitions)")
    print(f"run: {run.out} (progress.csv, test_returns.csv, config.json)")


def learn_over_ros(run: LearnRun, print_nodes: bool = False) -> int:
    """Player, student and the student's own simulator as separate processes."""
    from dcur_ros.bag.reader import open_bag

    prepare_out_dir(run.out, run.overwrite)
    info = open_bag(run.bag)
    env_id = run.env_id or str(info.provenance.get("dcur.env_id") or "")
    if not env_id:
        raise DcurError(f"bag {run.bag} has no dcur.env_id in its provenance; pass --env")
    run.out.mkdir(parents=True, exist_ok=True)
    nodes = learn_nodes(run, env_id)
    if print_nodes:
        print(format_nodes(nodes))
        return 0
    logs = run.out / LOGS_DIR
    print(f"dcur learn: namespace {run.namespace}; run directory {run.out}", flush=True)
    watcher = ProgressWatcher(run.out / "progress.csv", run.config.train.epochs,
                              f"learn {run.algo} {run.curriculum.spec} (ROS)")
    if not supervise(Supervisor(nodes), watcher, "learn",
                     f"progress so far in {run.out / 'progress.csv'} (logs in {logs})"):
        return 130
    row = watcher.last_row
    print(f"student done in {time.monotonic() - watcher.start:.0f} s: {row.get('epoch', '?')} epochs, "
          f"final test return {float(row.get('test_return_mean', 'nan')):.1f}, "
          f"window [{row.get('window_low')}, {row.get('window_high')})")
    print(f"run: {run.out} (progress.csv, test_returns.csv, config.json)")
    return 0
