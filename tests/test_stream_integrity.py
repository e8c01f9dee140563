"""Only a run's own nodes write into its exchanges, and what they send is checked (issues 20 and 34).

Real nodes in their own processes, and a forger: a plain rclpy program in the run's
namespace (tests/helpers/forger.py) that knows the namespace but not the run's token, and
sends well-formed forged requests, or serves forged replies.
"""

from __future__ import annotations

import re
import sys
import uuid

import numpy as np
import pytest

from dcur_ros.bag.reader import load_transitions
from tests.helpers.proctools import fake_transition, start_logger
from tests.helpers.project import ROOT, run_dcur
from tests.helpers.rosclient import ros_client, wait_for

pytestmark = pytest.mark.timeout(240)

FORGED_REWARD = 12345.0
SMALL = ["--env", "InvertedPendulum-v5", "--algo", "td3", "--seed", "3", "--steps-per-epoch", "1000",
         "--set", "start_steps=500", "--set", "update_after=300", "--set", "hidden_sizes=32,32",
         "--set", "num_test_episodes=3"]
OBS, ACT = 4, 1  # InvertedPendulum-v5
TOKEN = "dcur-test-token"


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
    assert f"intruder on {namespace}/logger/record: a request from forger without the run's token" in log, log
    assert "Traceback" not in log, log
    processes.stop("forger")
    arrays = load_transitions(out / "bag")
    assert len(arrays) > 0 and arrays.first_index == 0
    assert not np.any(arrays.rewards == FORGED_REWARD), "a forged transition was recorded"


def test_warn_mode_refuses_the_intruder_and_the_run_equals_in_process(processes, tmp_path, ros_env):
    """`dcur teach --intruders warn`: the forger's request is refused and logged; the bag is the run's."""
    from dcur_ros.results.runlog import read_progress
    from tests.helpers.csvtools import without_wall_time

    namespace = f"/forge/warn_{uuid.uuid4().hex[:6]}"
    ros_out, local_out = tmp_path / "ros", tmp_path / "local"
    args = [*SMALL, "--epochs", "2"]
    teach = processes.dcur("teach", "teach", *args, "--out", str(ros_out), "--namespace", namespace,
                           "--intruders", "warn")
    forged = forger(processes, "transitions", namespace, "--obs-dim", str(OBS), "--act-dim", str(ACT))
    local = run_dcur(["teach", "--in-process", *args, "--out", str(local_out)], env=ros_env, timeout=200)
    assert local.returncode == 0, local.stdout + local.stderr
    assert forged.wait(timeout=120) == 0, processes.log("forger")
    assert teach.wait(timeout=200) == 0, processes.log("teach")
    assert "refused: the request has not the run's token" in processes.log("forger"), processes.log("forger")
    log = (ros_out / "logs" / "logger.log").read_text()
    assert f"intruder on {namespace}/logger/record: a request from forger" in log, log
    ros_bag, local_bag = load_transitions(ros_out / "bag"), load_transitions(local_out / "bag")
    assert not np.any(ros_bag.rewards == FORGED_REWARD)
    for name in ("episode", "step", "observations", "actions", "rewards", "next_observations"):
        np.testing.assert_array_equal(getattr(ros_bag, name), getattr(local_bag, name), err_msg=name)
    assert without_wall_time(read_progress(ros_out)) == without_wall_time(read_progress(local_out))


@pytest.mark.parametrize(("case", "fields", "error"), [
    ("nan reward", {"reward": float("nan")}, "transition 2 has a reward value that is not finite (nan)"),
    ("observation size", {"observation": np.zeros(3), "next_observation": np.zeros(3)},
     "transition 2 has observation size 3 and action size 1, the environment's are 2 and 1"),
    ("step number", {"step": 7}, "transition 2 is step 7 of episode 1, which does not follow step 1 of "
                                 "episode 0"),
], ids=["nan-reward", "observation-size", "step-number"])
def test_a_bad_transition_fails_the_logger_and_is_never_written(processes, tmp_path, case, fields, error):
    from dcur_nodes.common import StopFlag
    from dcur_nodes.transport.recording import LoggerClient

    from dcur_ros.errors import DcurError

    bag = tmp_path / "bag"
    logger = start_logger(processes, bag)
    with ros_client("bad_producer") as (node, executor):
        client = LoggerClient(node, executor, StopFlag(), timeout_s=30.0)
        for index in range(2):
            client.write_transition(fake_transition(index))
        client.flush()
        client.write_transition(fake_transition(2, **fields))
        with pytest.raises(DcurError, match=re.escape(error)):
            client.flush()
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
                token_at = ros_args.index(next(a for a in ros_args if a.startswith("run_token:=")))
                del ros_args[token_at - 1:token_at + 1]  # a driver knows no token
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


def test_a_server_without_the_token_never_feeds_the_student(processes):
    """A second server of player/fetch, without the run's token: its reply fails the feed, naming the
    service, and nothing it sent is kept."""
    from dcur_nodes.transport.exchange import IntruderError

    from tests.helpers.player import ACT, OBS, make_feed

    forger(processes, "server", "/", "--obs-dim", str(OBS), "--act-dim", str(ACT), "--count", "700",
           "--linger", "60")
    wait_for(lambda: "forger: serving" in processes.log("forger"), 60, "the forged server")
    with ros_client("student", token=TOKEN) as (node, executor), pytest.raises(IntruderError) as raised:
        make_feed(node, executor, curriculum="all")
    assert "intruder on /player/fetch: a reply without the run's token" in str(raised.value), raised.value
    assert "forger: answered a fetch" in processes.log("forger"), "the forged reply came and was refused"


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


def test_a_request_without_the_token_fails_the_player_naming_it(processes, tmp_path):
    """The player serves only its run's student: a fetch without the token stops it (fail mode)."""
    from dcur_ros.transitions import random_arrays
    from tests.helpers.player import N, start_player, write_bag

    player = start_player(processes, write_bag(tmp_path / "teacher", random_arrays(N)), "all", "player",
                          "--ros-args", "-p", f"run_token:={TOKEN}")
    forger(processes, "fetch", "/", "--obs-dim", "11", "--act-dim", "3")
    assert player.wait(timeout=60) == 2, processes.log("player")
    log = processes.log("player")
    error = "dcur player: error: intruder on /player/fetch: a request from forger without the run's token"
    assert error in log, log
    assert "Traceback" not in log, log


def test_a_step_without_the_token_fails_the_simulator_naming_it(processes):
    """A simulator with a run's token steps only for the run's nodes."""
    from dcur_interfaces.srv import StepEnv

    from tests.helpers.rosclient import call

    simulator = processes.dcur("simulator", "node", "simulator", "--env", "Pendulum-v1", "--ros-args",
                               "-p", f"run_token:={TOKEN}")
    with ros_client("forger") as (node, executor):
        client = node.create_client(StepEnv, "sim/step")
        answer = call(node, executor, client, StepEnv.Request(action=[0.0], producer="forger"), timeout=60)
        assert not answer.success and "token" in answer.error
        assert simulator.wait(timeout=30) == 2, processes.log("simulator")
    log = processes.log("simulator")
    error = "dcur simulator: error: intruder on /sim/step: a request from forger without the run's token"
    assert error in log, log
    assert "Traceback" not in log, log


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
    tokens = {argv[-3] for argv in lines}
    assert len(tokens) == 1 and re.fullmatch(r"run_token:=dcur-[0-9a-f]{32}", tokens.pop()), warn.stdout
    launched = ET.parse(launch_file).getroot().findall("node")
    params = [[(p.get("name"), p.get("value")) for p in node.findall("param") if p.get("name")]
              for node in launched]
    assert all(names[1:] == [("intruders", "warn")] and names[0][0] == "run_token"
               for names in params), params
    default = run_dcur([*args, "--out", str(tmp_path / "fail"), "--print-nodes"], timeout=60)
    assert default.returncode == 0 and "intruders:=" not in default.stdout, default.stdout + default.stderr
    assert "run_token:=" in default.stdout and default.stdout.count(lines[0][-3]) == 0, "a token per run"
    local = run_dcur([*args, "--out", str(tmp_path / "local"), "--intruders", "warn", "--in-process"],
                     timeout=60)
    assert local.returncode == 2 and "--intruders warn applies over ROS" in local.stderr, local.stderr
    assert "Traceback" not in local.stderr and not (tmp_path / "local").exists()
