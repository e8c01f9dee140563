"""Only a run's own nodes write into its streams, and what they send is checked (issue 20).

Real nodes in their own processes, and a forger: a plain rclpy program in the run's
namespace (tests/helpers/forger.py) that publishes well-formed forged messages.
"""

from __future__ import annotations

import re
import sys
import time
import uuid
from types import SimpleNamespace

import numpy as np
import pytest
from dcur_nodes.transport import integrity
from dcur_nodes.transport.integrity import IntruderError, StreamGuard

from dcur_ros.bag.reader import load_transitions
from tests.helpers.proctools import start_logger
from tests.helpers.project import ROOT, run_dcur
from tests.helpers.rosclient import ros_client, wait_for

pytestmark = pytest.mark.timeout(240)

FORGED_REWARD = 12345.0
SMALL = ["--env", "InvertedPendulum-v5", "--algo", "td3", "--seed", "3", "--steps-per-epoch", "1000",
         "--set", "start_steps=500", "--set", "update_after=300", "--set", "hidden_sizes=32,32",
         "--set", "num_test_episodes=3"]
OBS, ACT = 4, 1  # InvertedPendulum-v5


def forger(processes, stream: str, namespace: str, *args: str):
    return processes.start("forger", [sys.executable, str(ROOT / "tests/helpers/forger.py"), stream,
                                      "--namespace", namespace, *args])


def test_forged_transitions_never_reach_the_bag_and_fail_the_run(processes, tmp_path, ros_env):
    namespace = f"/forge/run_{uuid.uuid4().hex[:6]}"
    out = tmp_path / "run"
    teach = processes.dcur("teach", "teach", *SMALL, "--epochs", "20", "--out", str(out),
                           "--namespace", namespace)
    forger(processes, "transitions", namespace, "--obs-dim", str(OBS), "--act-dim", str(ACT))
    assert teach.wait(timeout=180) != 0, processes.log("teach")
    log = processes.log("teach")
    assert f"intruder on {namespace}/transitions: node {namespace}/forger" in log, log
    assert "GID" in log and f"{namespace}/simulator" in log, "the intruder and the producer are named"
    assert "Traceback" not in log, log
    # An intruder is seen when its publisher matches, before it sends: the forger may not have sent yet.
    processes.stop("forger")
    arrays = load_transitions(out / "bag")
    assert len(arrays) > 0 and arrays.first_index == 0
    assert not np.any(arrays.rewards == FORGED_REWARD), "a forged transition was recorded"


def test_warn_mode_drops_the_intruders_stream_and_repairs_it(processes, tmp_path):
    """intruders:=warn: nothing forged is recorded, and what was dropped meanwhile is sent again."""
    from dcur_nodes.common import LATCHED_QOS
    from std_msgs.msg import UInt64

    steps, namespace = 3000, f"/forge/warn_{uuid.uuid4().hex[:6]}"
    bag = tmp_path / "bag"
    ns_args = ["--namespace", namespace]
    processes.dcur("simulator", "node", "simulator", "--env", "Hopper-v5", "--seed", "7", *ns_args)
    processes.dcur("logger", "node", "logger", "--out", str(bag), "--intruders", "warn", *ns_args)
    driver = processes.start("driver", [sys.executable, str(ROOT / "tests/helpers/step_driver.py"),
                                        "--steps", str(steps), "--out", str(tmp_path / "sent.npz"),
                                        "--prefix", namespace])
    forged = forger(processes, "transitions", namespace, "--obs-dim", "11", "--act-dim", "3", "--linger", "1")
    assert forged.wait(timeout=120) == 0, processes.log("forger")
    assert driver.wait(timeout=180) == 0, processes.log("driver")
    with ros_client("watcher") as (node, executor):
        recorded = []
        node.create_subscription(UInt64, f"{namespace}/logger/recorded", lambda m: recorded.append(m.data),
                                 LATCHED_QOS)

        def done() -> bool:
            executor.spin_once(timeout_sec=0.05)
            return bool(recorded) and recorded[-1] >= steps
        wait_for(done, 60, "the logger to record every transition again")
    assert processes.stop("logger") == 0, processes.log("logger")
    log = processes.log("logger")
    assert f"intruder on {namespace}/transitions: node {namespace}/forger" in log, log
    assert "the intruder is gone" in log, log
    arrays = load_transitions(bag)
    sent = np.load(tmp_path / "sent.npz")
    assert len(arrays) == steps and not np.any(arrays.rewards == FORGED_REWARD)
    np.testing.assert_array_equal(arrays.rewards, sent["rewards"])


@pytest.mark.parametrize(("case", "fields", "error"), [
    ("nan reward", {"reward": float("nan")}, "transition 2 has a reward value that is not finite (nan)"),
    ("observation size", {"observation": [0.0, 1.0, 2.0], "next_observation": [0.0, 1.0, 2.0]},
     "transition 2 has observation size 3 and action size 1, the environment's are 2 and 1"),
    ("step number", {"step": 7}, "transition 2 is step 7 of episode 0, which does not follow step 1 of "
                                 "episode 0"),
], ids=["nan-reward", "observation-size", "step-number"])
def test_a_bad_transition_fails_the_logger_and_is_never_written(processes, tmp_path, case, fields, error):
    from dcur_interfaces.msg import Transition as TransitionMsg
    from dcur_nodes.common import LOSSLESS_QOS

    bag = tmp_path / "bag"
    logger = start_logger(processes, bag)
    with ros_client("bad_publisher") as (node, _executor):
        publisher = node.create_publisher(TransitionMsg, "transitions", LOSSLESS_QOS)
        wait_for(lambda: publisher.get_subscription_count() >= 1, 60, "the logger to subscribe")
        for index in range(5):
            values = {"index": index, "step": index, "observation": [0.0, 1.0], "action": [0.5],
                      "next_observation": [1.0, 2.0], "reward": 1.0, **(fields if index == 2 else {})}
            publisher.publish(TransitionMsg(**values))
        assert logger.wait(timeout=30) == 3, case
    log = processes.log("logger")
    error_lines = [line for line in log.splitlines() if "error" in line]
    assert len(error_lines) == 1 and error in error_lines[0], log
    assert "Traceback" not in log
    assert len(load_transitions(bag)) == 2, "what came before the bad transition stays; it is not written"


def test_two_servers_of_a_sim_service_refuse_the_client(processes, tmp_path):
    namespace = f"/twice_{uuid.uuid4().hex[:6]}"
    for name in ("simulator", "driver"):
        processes.dcur(name, "node", "simulator", "--env", "Pendulum-v1", "--namespace", namespace,
                       "--ros-args", "-r", f"__node:={name}")
    with ros_client("looker") as (node, _executor):
        wait_for(lambda: node.count_services(f"{namespace}/sim/step") == 2, 60, "both servers")
    teacher = processes.dcur("teacher", "node", "teacher", "--out", str(tmp_path / "run"), "--epochs", "1",
                             "--steps-per-epoch", "2000", "--namespace", namespace)
    assert teacher.wait(timeout=120) == 2, processes.log("teacher")
    log = processes.log("teacher")
    # Seen at the first check (sim/describe) or, when this process discovers the second server
    # late, at the next call's recount.
    assert f"2 servers of {namespace}/sim/" in log, log
    assert f"{namespace}/simulator" in log and f"{namespace}/driver" in log, log
    assert "Traceback" not in log, log


def test_a_second_server_that_starts_mid_run_stops_the_client(processes, tmp_path):
    namespace = f"/later_{uuid.uuid4().hex[:6]}"
    processes.dcur("simulator", "node", "simulator", "--env", "Pendulum-v1", "--namespace", namespace)
    teacher = processes.dcur("teacher", "node", "teacher", "--out", str(tmp_path / "run"), "--epochs", "1",
                             "--steps-per-epoch", "1000000", "--namespace", namespace)
    wait_for(lambda: "training steps" in processes.log("teacher"), 120, "the teacher to start training")
    processes.dcur("driver", "node", "simulator", "--env", "Pendulum-v1", "--namespace", namespace,
                   "--ros-args", "-r", "__node:=driver")
    assert teacher.wait(timeout=120) == 2, processes.log("teacher")
    log = processes.log("teacher")
    assert f"2 servers of {namespace}/sim/" in log and f"{namespace}/driver" in log, log
    assert "Traceback" not in log, log


def test_a_driver_without_sim_act_is_stepped_one_by_one_with_the_same_results(tmp_path, ros_env):
    import shlex
    import subprocess

    from dcur_ros.results.runlog import read_progress
    from tests.helpers.csvtools import without_wall_time

    ros_out, local_out = tmp_path / "ros", tmp_path / "local"
    args = [*SMALL, "--epochs", "1", "--steps-per-epoch", "600"]  # random steps, then the policy's
    printed = run_dcur(["teach", *args, "--out", str(ros_out), "--print-nodes"], env=ros_env)
    assert printed.returncode == 0, printed.stdout + printed.stderr
    lines = [shlex.split(line) for line in printed.stdout.splitlines() if "dcur_nodes." in line]
    assert len(lines) == 3, printed.stdout
    started = []
    try:
        for argv in lines:
            module = argv[argv.index("-m") + 1]
            if module == "dcur_nodes.simulator":  # a robot's driver where the run's simulator would be
                ros_args = argv[argv.index("-m") + 2:]
                argv = [sys.executable, str(ROOT / "tests/helpers/plain_driver.py"), *ros_args]
            log = open(tmp_path / f"{module}.log", "w")  # noqa: SIM115 - the child owns it
            started.append((module, subprocess.Popen(argv, env=ros_env, cwd=ROOT, stdout=log,
                                                     stderr=subprocess.STDOUT, start_new_session=True)))
            log.close()
        teacher = dict(started)["dcur_nodes.teacher"]
        assert teacher.wait(timeout=180) == 0, (tmp_path / "dcur_nodes.teacher.log").read_text()
    finally:
        for _, process in started:
            if process.poll() is None:
                process.send_signal(2)
        for _, process in started:
            process.wait(timeout=30)
    teacher_log = (tmp_path / "dcur_nodes.teacher.log").read_text()
    assert "offers no sim/act; one sim/step call per step" in teacher_log, teacher_log
    local = run_dcur(["teach", "--in-process", *args, "--out", str(local_out)], env=ros_env)
    assert local.returncode == 0, local.stdout + local.stderr
    ros_bag, local_bag = load_transitions(ros_out / "bag"), load_transitions(local_out / "bag")
    assert len(ros_bag) == len(local_bag) == 600
    for name in ("episode", "step", "observations", "actions", "rewards", "next_observations"):
        np.testing.assert_array_equal(getattr(ros_bag, name), getattr(local_bag, name), err_msg=name)
    assert without_wall_time(read_progress(ros_out)) == without_wall_time(read_progress(local_out))


def test_a_forged_batch_never_reaches_the_student(processes, tmp_path):
    """A second publisher on player/batches fails the student's feed, naming it; nothing it sent is kept."""
    from dcur_nodes.transport.integrity import IntruderError

    from dcur_ros.transitions import random_arrays
    from tests.helpers.player import ACT, OBS, START, N, make_feed, start_player, write_bag

    start_player(processes, write_bag(tmp_path / "teacher", random_arrays(N)), "scale:c=1.0")
    forger(processes, "batch", "/", "--obs-dim", str(OBS), "--act-dim", str(ACT), "--count", "700")
    kept = []
    with ros_client("student") as (node, executor), pytest.raises(IntruderError) as raised:
        feed = make_feed(node, executor, curriculum="scale:c=1.0")
        kept.append(feed.teacher)
        wait_for(lambda: "forger: published" in processes.log("forger"), 60, "the forged batch")
        for t in range(START, N):  # a running student: the next message after the forger came fails it
            feed.window(t)
    assert "intruder on /player/batches: node /forger" in str(raised.value), raised.value
    assert "its producer is node /player" in str(raised.value)
    for teacher in kept:  # whatever arrived before the forger was seen is the player's own
        assert not np.any(teacher.rew_buf[:teacher.size] == FORGED_REWARD)


@pytest.mark.parametrize(("case", "error"), [
    ("nan reward", "transition 1000 has a reward value that is not finite (nan)"),
    ("step number", "transition 1000 is step 7 of episode 2, which does not follow step 199 of episode 2"),
], ids=["nan-reward", "step-number"])
def test_a_bad_batch_fails_the_student_and_is_never_kept(processes, tmp_path, case, error):
    from dcur_ros.messages.checks import InvalidTransition
    from dcur_ros.transitions import random_arrays
    from tests.helpers.player import START, N, make_feed, start_player, write_bag

    arrays = random_arrays(N)
    if case == "nan reward":
        arrays.rewards[1000] = np.nan
    else:
        arrays.step[1000] = 7
    start_player(processes, write_bag(tmp_path / "teacher", arrays), "all")
    with ros_client("student") as (node, executor):
        feed = make_feed(node, executor)
        with pytest.raises(InvalidTransition, match=re.escape(error)):
            feed.window(START)
        assert feed.teacher.size == 700, "the batch before the bad one is kept, the bad one is not"


def test_a_forged_progress_fails_the_player_naming_it(processes, tmp_path):
    """The player takes steps only from its student: a second publisher on student/progress stops it."""
    from dcur_interfaces.msg import StudentProgress
    from dcur_nodes.common import LOSSLESS_QOS

    from dcur_ros.transitions import random_arrays
    from tests.helpers.player import START, N, start_player, write_bag

    player = start_player(processes, write_bag(tmp_path / "teacher", random_arrays(N)), "all")
    with ros_client("student") as (node, _), ros_client("forger") as (forger_node, _):
        progress = node.create_publisher(StudentProgress, "student/progress", LOSSLESS_QOS)
        wait_for(lambda: progress.get_subscription_count() > 0, 60, "the player")
        progress.publish(StudentProgress(step=START))
        wait_for(lambda: "bound to its producer" in processes.log("player"), 30, "the player to bind")
        forged = forger_node.create_publisher(StudentProgress, "student/progress", LOSSLESS_QOS)
        wait_for(lambda: forged.get_subscription_count() > 0, 60, "the player to match the forger")
        forged.publish(StudentProgress(step=START + 50))
        assert player.wait(timeout=30) == 2, processes.log("player")
    log = processes.log("player")
    assert "dcur player: error: intruder on /student/progress: node /forger" in log, log
    assert "its producer is node /student" in log and "Traceback" not in log, log


def test_a_forged_acknowledgement_fails_the_simulator_naming_it(processes):
    """Only the run's logger may acknowledge the simulator's transitions (or ask for them again)."""
    from dcur_nodes.common import LATCHED_QOS
    from std_msgs.msg import UInt64

    simulator = processes.dcur("simulator", "node", "simulator", "--env", "Pendulum-v1")
    with ros_client("logger") as (node, _), ros_client("forger") as (forger_node, _):
        ack = node.create_publisher(UInt64, "logger/recorded", LATCHED_QOS)
        wait_for(lambda: ack.get_subscription_count() > 0, 60, "the simulator")
        ack.publish(UInt64(data=0))
        wait_for(lambda: "bound to its producer" in processes.log("simulator"), 30, "the simulator to bind")
        forged = forger_node.create_publisher(UInt64, "logger/recorded", LATCHED_QOS)
        wait_for(lambda: forged.get_subscription_count() > 0, 60, "the simulator to match the forger")
        forged.publish(UInt64(data=10**6))
        assert simulator.wait(timeout=30) == 2, processes.log("simulator")
    log = processes.log("simulator")
    assert "dcur simulator: error: intruder on /logger/recorded: node /forger" in log, log
    assert "its producer is node /logger" in log and "Traceback" not in log, log




def test_the_intruders_flag_reaches_every_node_and_is_refused_in_process(tmp_path):
    import shlex
    import xml.etree.ElementTree as ET

    args = ["teach", "--env", "Pendulum-v1", "--epochs", "1", "--seed", "0", "--namespace", "/lab/w"]
    launch_file = tmp_path / "w.launch.xml"
    warn = run_dcur([*args, "--out", str(tmp_path / "warn"), "--intruders", "warn", "--print-nodes",
                     "--write-launch", str(launch_file)], timeout=60)
    assert warn.returncode == 0, warn.stderr
    lines = [shlex.split(line) for line in warn.stdout.splitlines()]
    assert len(lines) == 3 and all(argv[-2:] == ["-p", "intruders:=warn"] for argv in lines), warn.stdout
    launched = ET.parse(launch_file).getroot().findall("node")
    assert [[(p.get("name"), p.get("value")) for p in node.findall("param") if p.get("name")]
            for node in launched] == [[("intruders", "warn")]] * 3
    default = run_dcur([*args, "--out", str(tmp_path / "fail"), "--print-nodes"], timeout=60)
    assert default.returncode == 0 and "intruders:=" not in default.stdout, default.stdout + default.stderr
    local = run_dcur([*args, "--out", str(tmp_path / "local"), "--intruders", "warn", "--in-process"],
                     timeout=60)
    assert local.returncode == 2 and "--intruders warn applies over ROS" in local.stderr, local.stderr
    assert "Traceback" not in local.stderr and not (tmp_path / "local").exists()


def test_warn_mode_student_drops_a_forged_batch_and_equals_in_process(processes, tmp_path, ros_env):
    """`dcur learn --intruders warn`: a forged batch is dropped and named, the student's data sent again."""
    from dcur_ros.results.runlog import read_progress
    from dcur_ros.transitions import random_arrays
    from tests.helpers.csvtools import without_wall_time
    from tests.helpers.player import write_bag

    bag = write_bag(tmp_path / "teacher", random_arrays(3000))  # Hopper-v5's sizes
    namespace = f"/forge/student_{uuid.uuid4().hex[:6]}"
    ros_out, local_out = tmp_path / "ros", tmp_path / "local"
    common = ["learn", "--bag", str(bag), "--curriculum", "scale:c=1.0", "--algo", "td3", "--seed", "91",
              "--epochs", "1", "--steps-per-epoch", "1000", "--set", "update_after=300",
              "--set", "hidden_sizes=32,32", "--set", "num_test_episodes=1"]
    learn = processes.dcur("learn", *common, "--out", str(ros_out), "--namespace", namespace,
                           "--intruders", "warn")
    forged = forger(processes, "batch", namespace, "--obs-dim", "11", "--act-dim", "3", "--linger", "3")
    local = run_dcur([*common, "--in-process", "--out", str(local_out)], env=ros_env, timeout=120)
    assert local.returncode == 0, local.stdout + local.stderr
    assert forged.wait(timeout=60) == 0, processes.log("forger")
    assert learn.wait(timeout=120) == 0, processes.log("learn")
    log = (ros_out / "logs" / "student.log").read_text()
    assert f"intruder on {namespace}/player/batches: node {namespace}/forger" in log, log
    assert "the intruder is gone" in log, log
    assert without_wall_time(read_progress(ros_out)) == without_wall_time(read_progress(local_out))


class GraphStandIn:
    """What a StreamGuard asks of its node: the ROS graph's publishers by topic, as a test sets them, and
    timers, which the test fires itself."""

    def __init__(self, namespace: str = "/run") -> None:
        self.namespace = namespace
        self.publishers: dict[str, list[tuple[str, str, list[int]]]] = {}
        self.timers: list[TimerStandIn] = []

    def resolve_topic_name(self, topic: str) -> str:
        return f"{self.namespace}/{topic}"

    def get_namespace(self) -> str:
        return self.namespace

    def get_publishers_info_by_topic(self, topic: str) -> list[SimpleNamespace]:
        return [SimpleNamespace(node_name=node, node_namespace=namespace, endpoint_gid=gid)
                for node, namespace, gid in self.publishers.get(topic, [])]

    def get_node_names_and_namespaces(self) -> list[tuple[str, str]]:
        return [(node, namespace) for entries in self.publishers.values() for node, namespace, _ in entries]

    def get_logger(self) -> SimpleNamespace:
        return SimpleNamespace(info=lambda text: None, warning=lambda text: None)

    def create_timer(self, period: float, callback) -> TimerStandIn:
        self.timers.append(TimerStandIn(callback))
        return self.timers[-1]

    def fire_timers(self) -> None:
        for timer in self.timers:
            if not timer.canceled:
                timer.callback()


class TimerStandIn:
    def __init__(self, callback) -> None:
        self.callback = callback
        self.canceled = False

    def cancel(self) -> None:
        self.canceled = True

    def reset(self) -> None:
        self.canceled = False

    def is_canceled(self) -> bool:
        return self.canceled


def gid(process: int, entity: int) -> list[int]:
    """A 16-byte GID: a 12-byte participant prefix for `process`, then the entity id."""
    return [1, 15, process, *[0] * 9, 0, 0, entity, 3]


def guard_on(graph: GraphStandIn, topic: str, policy: str = "fail", matched: int | None = None,
             **options) -> tuple[StreamGuard, list]:
    """A guard on `topic` whose reader matches the publishers the graph lists (or `matched` of them), and
    the messages it delivers."""
    delivered: list = []
    guard = StreamGuard(graph, topic, "logger", delivered.append, policy=policy, **options)
    listed = f"/run/{topic}"
    guard.attach(SimpleNamespace(get_publisher_count=lambda: len(graph.publishers.get(listed, []))
                                 if matched is None else matched))
    return guard, delivered


UNNAMED = ("_NODE_NAME_UNKNOWN_", "_NODE_NAMESPACE_UNKNOWN_")
real_sleep = time.sleep


@pytest.fixture
def no_sleeping(monkeypatch):
    """A guard never sleeps in a callback: it holds the message and looks again from a timer."""
    def refuse(seconds):
        raise AssertionError(f"the guard slept {seconds} s in a callback")
    monkeypatch.setattr(integrity.time, "sleep", refuse)


def test_an_unnamed_publisher_of_a_bound_producers_process_is_that_producer(no_sleeping):
    """After a lease expiry the graph can list a logger's endpoints before it names their node: its resend
    publisher is known by its process, which the acknowledgement stream was bound to while named."""
    graph = GraphStandIn()
    graph.publishers["/run/logger/recorded"] = [("logger", "/run", gid(7, 1))]
    assert guard_on(graph, "logger/recorded")[0].judge() == integrity.USE
    graph.publishers["/run/logger/resend/transitions"] = [(*UNNAMED, gid(7, 2))]
    resend, _ = guard_on(graph, "logger/resend/transitions")
    assert resend.judge() == integrity.USE
    assert (resend.bound.node, resend.bound.namespace) == ("logger", "/run")


def test_an_unnamed_publisher_of_another_process_is_held_for_and_then_an_intruder(monkeypatch, no_sleeping):
    monkeypatch.setattr(integrity, "LIST_WAIT_S", 0.2)
    graph = GraphStandIn()
    graph.publishers["/run/logger/recorded"] = [("logger", "/run", gid(7, 1))]
    assert guard_on(graph, "logger/recorded")[0].judge() == integrity.USE
    graph.publishers["/run/logger/resend/transitions"] = [(*UNNAMED, gid(8, 2))]
    errors: list = []
    resend, delivered = guard_on(graph, "logger/resend/transitions", on_error=errors.append)
    resend.receive(1)
    assert resend.held and not delivered and not errors
    real_sleep(0.25)
    graph.fire_timers()
    assert len(errors) == 1 and "an unnamed node" in str(errors[0]) and isinstance(errors[0], IntruderError)
    assert not resend.held and not delivered, "what was held is dropped, never used"


def test_an_unnamed_intruder_holds_the_stream_then_drops_it_until_it_is_gone(monkeypatch, no_sleeping):
    """Warn mode: what comes while an unnamed second publisher is matched is held, not used; once the wait
    for its name is over it is an intruder, known by its GID, and what was held is dropped; when it is gone
    the stream is used again and asked for what was dropped (on_clean)."""
    monkeypatch.setattr(integrity, "LIST_WAIT_S", 0.2)
    graph = GraphStandIn()
    graph.publishers["/run/logger/recorded"] = [("logger", "/run", gid(7, 1))]
    repaired: list = []
    guard, delivered = guard_on(graph, "logger/recorded", policy="warn", on_clean=lambda: repaired.append(1))
    guard.receive(0)
    graph.publishers["/run/logger/recorded"].append((*UNNAMED, gid(8, 1)))
    guard.receive(1)
    guard.receive(2)
    assert delivered == [0] and list(guard.held) == [1, 2]
    real_sleep(0.25)
    graph.fire_timers()
    assert guard.intruders and not guard.held and delivered == [0]
    guard.receive(3)
    assert delivered == [0] and guard.dropped == 3
    graph.publishers["/run/logger/recorded"].pop()
    guard.receive(4)
    assert delivered == [0, 4] and repaired == [1] and not guard.intruders


def test_a_message_before_the_graph_lists_any_publisher_is_held_and_used_once_it_does(no_sleeping):
    """Under load the transport can deliver before the graph lists the publisher, for over LIST_WAIT_S: the
    messages are held, in order, and used once the producer is listed, from the guard's timer, without a
    further message; nothing was lost, so nothing is asked for again."""
    graph = GraphStandIn()
    repaired: list = []
    guard, delivered = guard_on(graph, "logger/recorded", matched=1, on_clean=lambda: repaired.append(1))
    for number in range(3):
        guard.receive(number)
    graph.fire_timers()
    assert list(guard.held) == [0, 1, 2] and not delivered and guard.bound is None
    graph.publishers["/run/logger/recorded"] = [("logger", "/run", gid(7, 1))]
    graph.fire_timers()
    assert delivered == [0, 1, 2] and not guard.held and not repaired
    assert (guard.bound.node, guard.bound.namespace) == ("logger", "/run")
    guard.receive(3)
    assert delivered == [0, 1, 2, 3]


def test_more_held_than_the_limit_drops_the_oldest_and_asks_again(monkeypatch, no_sleeping):
    monkeypatch.setattr(integrity, "HOLD_LIMIT", 2)
    graph = GraphStandIn()
    repaired: list = []
    guard, delivered = guard_on(graph, "logger/recorded", matched=1, on_clean=lambda: repaired.append(1))
    for number in range(5):
        guard.receive(number)
    graph.publishers["/run/logger/recorded"] = [("logger", "/run", gid(7, 1))]
    guard.receive(5)
    assert delivered == [3, 4, 5] and repaired == [1]


def test_a_publisher_the_graph_never_lists_is_an_intruder_after_the_grace(monkeypatch, no_sleeping):
    monkeypatch.setattr(integrity, "UNLISTED_GRACE_S", 0.05)
    guard, delivered = guard_on(GraphStandIn(), "logger/recorded", matched=1)
    guard.receive(0)
    real_sleep(0.1)
    with pytest.raises(IntruderError, match="does not list"):
        guard.receive(1)
    assert not delivered and not guard.held


def test_a_stream_that_follows_another_is_held_until_that_one_is_bound(no_sleeping):
    graph = GraphStandIn()
    graph.publishers["/run/logger/recorded"] = [("logger", "/run", gid(7, 1))]
    graph.publishers["/run/logger/resend/transitions"] = [("logger", "/run", gid(7, 2))]
    first, _ = guard_on(graph, "logger/recorded")
    resend, delivered = guard_on(graph, "logger/resend/transitions", follows=first)
    resend.receive(0)
    resend.receive(1)
    graph.fire_timers()
    assert list(resend.held) == [0, 1] and not delivered
    assert first.judge() == integrity.USE
    graph.fire_timers()
    assert delivered == [0, 1] and resend.bound.gid == integrity.gid_text(gid(7, 2))
