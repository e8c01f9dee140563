"""Runs over ROS: every node its own process, in the run's own namespace.

`teach_nodes(run)` and `learn_nodes(cohort)` say which nodes a run starts and with which
parameters: they write the run's parameters file (OUT/ros/params.yaml) and give each
node's command line, `python -m dcur_nodes.NAME --ros-args -r __ns:=NS --params-file
FILE`. `teach_over_ros` and `learn_over_ros` start them under the `Supervisor`, show
progress from the run's progress.csv and end with a summary. Students run as a cohort; a
single student is a cohort of one. Nothing here imports rclpy.

A run with `resume` continues from OUT/checkpoint: the launcher cuts the bag back to
the checkpoint (recovering it first if the logger died), writes the environments'
states for the simulator (`restore`), and starts the logger continuing the bag
(`append`) and the teacher or student resuming (`resume`).
"""

from __future__ import annotations

import dataclasses
import json
import shlex
import sys
import time
from pathlib import Path

from dcur_ros.bag.reader import open_bag, read_provenance
from dcur_ros.cohort.schedule import curricula_spec
from dcur_ros.errors import DcurError, NodeDied
from dcur_ros.launch.launch_file import write_launch_file
from dcur_ros.launch.nodes import (
    STUDENT,
    TEACHER,
    cohort_member_entry,
    hyperparameter_values,
    node_command,
    run_parameters,
    write_parameters_file,
)
from dcur_ros.launch.resuming import start_cohort, start_run, write_cohort_file
from dcur_ros.launch.supervisor import NodeSpec, Supervisor
from dcur_ros.namespaces import member_namespace, run_token
from dcur_ros.provenance import teacher_provenance
from dcur_ros.results.resume import prepare_bag, write_restore_file
from dcur_ros.results.student_checkpoint import write_member_restore_files
from dcur_ros.run import LearnCohort, LearnRun, TeachRun, as_cohort
from dcur_ros.sim import env_spec_of, episode_limit, make_env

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
        return episode_limit(env_spec_of(env, env_id), max_ep_len) or 0
    finally:
        env.close()


def _require_namespace(run: TeachRun | LearnCohort) -> str:
    if not run.ros or not run.namespace:
        raise DcurError("a run over ROS needs a namespace; build it with TeachRun.create / LearnRun.create")
    return run.namespace


def teach_nodes(run: TeachRun, restore: Path | None = None) -> list[NodeSpec]:
    """Simulator, logger and teacher of `run`; writes their parameters to OUT/ros/params.yaml.

    `restore` (a resumed run): the checkpoint's environment states for the simulator;
    the logger then continues the bag and the teacher its checkpoint.
    """
    namespace = _require_namespace(run)
    train = run.config.train
    robot = run.robot_spec()
    limit = ((episode_limit(robot.env_spec(), train.max_ep_len) or 0) if robot is not None
             else max_episode_steps(run.env_id, train.max_ep_len))
    params = {
        "simulator": {"env_id": run.env_id, "seed": run.seed, "max_episode_steps": limit,
                      "restore": "" if restore is None else str(restore.resolve()), "prepare_acting": True,
                      "robot": run.robot},
        "logger": {"out": str(run.bag_path.resolve()), "provenance": json.dumps(teacher_provenance(run)),
                   "overwrite": (run.overwrite or run.resume) and restore is None,
                   "append": restore is not None, "compression": run.compression,
                   "max_bag_size": run.max_bag_size, "total": train.epochs * train.steps_per_epoch},
        # The launcher has prepared the run directory, so the teacher writes its files into it.
        "teacher": {"algo": run.algo, **run_parameters(TEACHER, run), "prepared": True,
                    "resume": restore is not None, "wait_for_logger": True,
                    # A robot's test episodes run on it (or its test twin), through sim/eval.
                    **({"test_env": "simulator"} if robot is not None else {}),
                    **hyperparameter_values(run.config)},
    }
    params_file = write_parameters_file(run.out / PARAMETERS_FILE, params)
    token = run_token()
    return [_node(name, namespace, params_file, run, token, main=name == "teacher") for name in params]


def _node(name: str, namespace: str, params_file: Path, run: TeachRun | LearnRun | LearnCohort, token: str,
          main: bool = False, label: str = "") -> NodeSpec:
    """Node `name` of `run` in `namespace`, reading `params_file`, logging to OUT/logs/<label>.log.

    `token` is the run's (every node of a run gets the same); `label` (default: the name) tells
    apart nodes of one kind; `main` is the node whose exit ends the run.
    """
    label = label or name
    command = node_command(name, namespace, params_file, intruders=run.intruders, token=token)
    return NodeSpec(label, command, main=main,
                    log_path=run.out / LOGS_DIR / f"{label}.log")


def format_nodes(nodes: list[NodeSpec]) -> str:
    """The exact command line of every node, one per line, for a robot's own launch system."""
    return "\n".join(shlex.join(node.argv) for node in nodes)


def show_planned_nodes(nodes: list[NodeSpec], print_nodes: bool, write_launch: Path | None) -> int:
    """`--print-nodes` and `--write-launch FILE`: the run's nodes described from one list, none started."""
    if print_nodes:
        print(format_nodes(nodes))
    if write_launch is not None:
        launch, *params = write_launch_file(write_launch, nodes)
        print(f"launch file: {launch} (parameters: {', '.join(map(str, params))})",
              file=sys.stderr if print_nodes else sys.stdout)
    return 0


def teach_over_ros(run: TeachRun, print_nodes: bool = False, write_launch: Path | None = None,
                   students: LearnRun | LearnCohort | None = None) -> int:
    """Simulator, teacher and logger as three processes; the bag goes to OUT/bag.

    `students` (they follow this teacher: `LearnRun.follow` is its namespace) start beside it,
    as `learn_over_ros` would start them, and the run ends when the teacher and they are done.
    """
    planning = print_nodes or write_launch is not None
    start = start_run(run, planning)
    if start.done and students is None:
        return 0
    loaded, restore = start.loaded, None
    if loaded is not None:
        prepare_bag(run.bag_path, loaded)
        restore = write_restore_file(run.out, loaded)
    run.out.mkdir(parents=True, exist_ok=True)
    nodes = [] if start.done else teach_nodes(run, restore)
    cohort = None
    if students is not None:
        cohort = as_cohort(students)
        learning = prepare_learn_nodes(cohort, planning, env_id=run.env_id)
        # One supervisor for both runs: the students' nodes get names of their own.
        nodes += [dataclasses.replace(node, name=f"students/{node.name}") for node in learning or []]
    if planning:
        return show_planned_nodes(nodes, print_nodes, write_launch)
    logs = run.out / LOGS_DIR
    print(f"dcur teach: namespace {run.namespace}; run directory {run.out}", flush=True)
    if cohort is not None:
        print(f"dcur teach: {len(cohort.members)} live student(s) in namespace {cohort.namespace}; "
              f"directory {cohort.out}", flush=True)
    watcher = ProgressWatcher(run.out / "progress.csv", run.config.train.epochs,
                              f"teach {run.algo} {run.env_id} (ROS)")
    supervisor = Supervisor(nodes)
    if not supervise(supervisor, watcher, "teach", f"the bag so far is in {run.bag_path} (logs in {logs})"):
        return 130
    if not start.done and supervisor.exit_codes.get("logger") != 0:
        raise DcurError(f"logger did not close {run.bag_path} cleanly "
                        f"(exit code {supervisor.exit_codes.get('logger')}); see {logs / 'logger.log'}")
    if not start.done:
        _print_teach_summary(run, watcher)
    if cohort is not None:
        for member in cohort.members:
            print(f"student: {member.out} ({member.curriculum.spec}, seed {member.seed})")
    return 0


def _print_teach_summary(run: TeachRun, watcher: ProgressWatcher) -> None:
    info = open_bag(run.bag_path)
    row = watcher.last_row
    elapsed = time.monotonic() - watcher.start
    print(f"teacher done in {elapsed:.0f} s: {row.get('epoch', '?')} epochs, "
          f"{row.get('env_steps', '?')} env steps, final test return "
          f"{float(row.get('test_return_mean', 'nan')):.1f}")
    count = 0 if info.first_index is None else info.last_index - info.first_index + 1
    print(f"bag: {run.bag_path} ({count} transitions)")
    print(f"run: {run.out} (progress.csv, test_returns.csv, config.json)")


def learn_nodes(run: LearnRun | LearnCohort, env_id: str,
                restore: list[Path] | None = None) -> list[NodeSpec]:
    """One player, a simulator per member and one student node for all of them.

    A single student (a cohort of one) has its simulator in its own namespace; member i of
    a cohort has its own in NS/m<i>. The player plays the members' curricula joined by ';'
    and releases by their union; the student's `cohort` parameter names each member's
    curriculum, seed and run directory (a single student's are its own parameters).
    Parameters go to OUT/ros/params.yaml (and a cohort's simulators' to
    OUT/ros/simulator_m<i>.yaml). `restore` (a resumed cohort): member i's environment
    states for its simulator, `restore[i]`; the student node then continues the checkpoint.
    """
    cohort = as_cohort(run)
    namespace = _require_namespace(cohort)
    first = cohort.members[0]
    train = first.config.train
    curricula = curricula_spec(cohort.curricula)
    limit = max_episode_steps(env_id, train.max_ep_len)
    simulators = [{"env_id": env_id, "seed": member.seed, "max_episode_steps": limit,
                   "restore": "" if restore is None else str(restore[i].resolve())}
                  for i, member in enumerate(cohort.members)]
    student = {"algo": first.algo, **run_parameters(STUDENT, first)}
    if not cohort.single:
        # The members' shared fields, then the cohort's own (its directory, checkpoints and device).
        student.update(run_parameters(STUDENT, cohort), curriculum=curricula,
                       cohort=json.dumps([cohort_member_entry(m) for m in cohort.members]))
    # A live player follows the teacher's namespace; the bag it will close is still recorded.
    source = {"follow": first.follow, "follow_timeout": first.follow_timeout} if first.follow else {}
    params = {
        "player": {"bag": str(first.bag.resolve()), **source, "curriculum": curricula,
                   "start_step": train.update_after, "refresh_every": train.update_every},
        **({"simulator": simulators[0]} if cohort.single else {}),
        "student": {**student, "prepared": True, "resume": restore is not None,
                    **hyperparameter_values(first.config)},
    }
    params_file = write_parameters_file(cohort.out / PARAMETERS_FILE, params)
    token = run_token()
    nodes = [_node("player", namespace, params_file, cohort, token)]
    if cohort.single:
        nodes.append(_node("simulator", namespace, params_file, cohort, token))
    else:
        for i, simulator in enumerate(simulators):
            sim_file = write_parameters_file(cohort.out / PARAMETERS_FILE.parent / f"simulator_m{i}.yaml",
                                             {"simulator": simulator})
            member_ns = f"{namespace.rstrip('/')}/{member_namespace(i)}"
            nodes.append(_node("simulator", member_ns, sim_file, cohort, token, label=f"simulator_m{i}"))
    return [*nodes, _node("student", namespace, params_file, cohort, token, main=True)]


def data_env_id(run: LearnRun) -> str:
    """The environment of `run`'s teacher data: its bag's provenance, or a followed teacher's config.json."""
    if run.follow and not (run.bag / "metadata.yaml").is_file():
        from dcur_ros.results.runlog import read_config

        return run.env_id_of_data({"dcur.env_id": read_config(run.bag.parent).get("env_id")})
    return run.env_id_of_data(read_provenance(run.bag))


def prepare_learn_nodes(cohort: LearnCohort, planning: bool,
                        env_id: str | None = None) -> list[NodeSpec] | None:
    """The nodes of `cohort`, its directories prepared (or its checkpoint loaded); None: already done.

    `env_id` is the teacher data's environment when its bag cannot tell yet (a teacher starting
    beside its live students).
    """
    start = start_cohort(cohort, planning)
    if start.done:
        return None
    loaded = start.loaded
    first = cohort.members[0]
    env_id = first.env_id or env_id or data_env_id(first)
    cohort.out.mkdir(parents=True, exist_ok=True)
    restore = None if loaded is None else write_member_restore_files(cohort.out, loaded)
    nodes = learn_nodes(cohort, env_id, restore)
    if not planning:
        write_cohort_file(cohort)
    return nodes


def learn_over_ros(run: LearnRun | LearnCohort, print_nodes: bool = False,
                   write_launch: Path | None = None) -> int:
    """A student or a cohort over ROS: its player, its members' simulators and one student node, as processes.

    The student node checkpoints every `checkpoint_every` epochs to OUT/checkpoint, as
    in-process. With `resume` it continues from there: member i's simulator restores
    OUT/checkpoint/restore_m<i>.json (its environments' states), the student node loads the
    checkpoint (and restores its members' local test environments), and each member's CSVs
    keep their rows up to the checkpoint's epoch. Without a checkpoint it starts again from
    the beginning.
    """
    cohort = as_cohort(run)
    planning = print_nodes or write_launch is not None
    nodes = prepare_learn_nodes(cohort, planning)
    if nodes is None:
        return 0
    if planning:
        return show_planned_nodes(nodes, print_nodes, write_launch)
    first = cohort.members[0]
    logs = cohort.out / LOGS_DIR
    count = len(cohort.members)
    if cohort.single:
        what, desc = "", f"learn {first.algo} {first.curriculum.spec} (ROS)"
        where = f"progress so far in {first.out / 'progress.csv'} (logs in {logs})"
    else:
        what, desc = f"cohort of {count}; ", f"learn {first.algo} cohort of {count} (ROS)"
        where = f"progress so far in each member's progress.csv under {cohort.out} (logs in {logs})"
    print(f"dcur learn: {what}namespace {cohort.namespace}; {'run ' if cohort.single else ''}directory "
          f"{cohort.out}", flush=True)
    # Members finish each epoch together; the last one's log is written last.
    watcher = ProgressWatcher(cohort.members[-1].out / "progress.csv", first.config.train.epochs, desc)
    if not supervise(Supervisor(nodes), watcher, "learn", where):
        return 130
    row = watcher.last_row
    elapsed = time.monotonic() - watcher.start
    if cohort.single:
        print(f"student done in {elapsed:.0f} s: {row.get('epoch', '?')} epochs, "
              f"final test return {float(row.get('test_return_mean', 'nan')):.1f}, "
              f"window [{row.get('window_low')}, {row.get('window_high')})")
        print(f"run: {first.out} (progress.csv, test_returns.csv, config.json)")
        return 0
    print(f"cohort done in {elapsed:.0f} s: {count} members, {row.get('epoch', '?')} epochs each")
    for member in cohort.members:
        print(f"run: {member.out} ({member.curriculum.spec}, seed {member.seed})")
    return 0
