"""Both rclpy wait paths (private fast path, public executor) give the same transitions.

Four simulator nodes (two forced onto each path with DCUR_RCLPY_FAST_PATH) are driven
by two client processes (one forced onto each path) through `SimulatorClient`, the same
seeded actions for every (client, server) pair; every pair must see identical
transitions, responses and published transitions alike, and every process must report
the path it was forced onto.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from tests.helpers.project import ROOT
from tests.helpers.rosclient import wait_for

pytestmark = pytest.mark.timeout(120)

STEPS = 300
EPISODE_STEPS = 40
PATHS = {"fast": "1", "public": "0"}

CLIENT = r"""
import json, sys
import numpy as np
import rclpy
from dcur_interfaces.msg import Transition
from dcur_nodes.common import LOSSLESS_QOS, init_ros, shutdown_ros, spin_until
from dcur_nodes.transport.clients import SimulatorClient
from dcur_nodes.transport.waitset import fast_path_status

out, steps, prefixes = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
stop = init_ros()
node = rclpy.create_node("waitset_client")
executor = rclpy.executors.SingleThreadedExecutor()
executor.add_node(node)
result = {"client_fast": None, "runs": {}, "published": {}}
try:
    result["client_fast"], result["why"] = fast_path_status(node.context)
    for prefix in prefixes:
        env = SimulatorClient(node, executor, stop, prefix)
        assert env.fast_path == result["client_fast"]
        published = []
        node.create_subscription(Transition, f"{prefix}/transitions",
                                 lambda m: published.append([m.index, m.reward]), LOSSLESS_QOS)
        env.wait_for_transition_subscribers(1)
        rng = np.random.default_rng(11)
        low, high = np.array(env.spec.action_low), np.array(env.spec.action_high)
        rows = [env.reset().tolist()]
        for _ in range(steps):
            t = env.step(rng.uniform(low, high))
            rows.append([t.index, t.episode, t.step, t.observation.tolist(), t.action.tolist(),
                         t.reward, t.next_observation.tolist(), t.terminated, t.truncated])
            if t.done:
                rows.append(env.reset().tolist())
        spin_until(node, lambda: len(published) >= steps, stop, 30, "transitions", executor)
        result["runs"][prefix] = rows
        result["published"][prefix] = published
finally:
    shutdown_ros(node)
with open(out, "w") as f:
    json.dump(result, f)
"""


def test_fast_and_public_paths_give_identical_transitions(processes, ros_env, tmp_path):
    from dcur_nodes.transport import waitset

    problem = waitset.capability_problem()
    if problem is not None:
        pytest.skip(f"the fast path cannot be forced here: {problem}")
    base_env = processes.env
    servers = {}
    for server in PATHS:
        for client in PATHS:
            prefix = f"/{client}_to_{server}"
            processes.env = dict(base_env, DCUR_RCLPY_FAST_PATH=PATHS[server])
            processes.start(f"sim_{client}_to_{server}", [
                sys.executable, "-m", "dcur_nodes.simulator", "--ros-args", "-r", f"__ns:={prefix}",
                "-p", "env_id:=Pendulum-v1", "-p", "seed:=5", "-p", f"max_episode_steps:={EPISODE_STEPS}"])
            servers[client, server] = prefix
    processes.env = base_env
    clients = {}
    for client in PATHS:
        out = tmp_path / f"client_{client}.json"
        prefixes = [servers[client, server] for server in PATHS]
        env = dict(base_env, DCUR_RCLPY_FAST_PATH=PATHS[client])
        clients[client] = (out, subprocess.Popen(
            [sys.executable, "-c", CLIENT, str(out), str(STEPS), *prefixes], env=env, cwd=ROOT,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True))
    results = {}
    try:
        for client, (out, child) in clients.items():
            output, _ = child.communicate(timeout=90)
            assert child.returncode == 0, f"client {client} failed:\n{output}"
            results[client] = json.loads(out.read_text())
    finally:
        for _, child in clients.values():
            if child.poll() is None:
                child.kill()
                child.wait()

    for client, result in results.items():
        assert result["client_fast"] is (client == "fast"), result
    runs = {(client, server): results[client]["runs"][servers[client, server]]
            for client in PATHS for server in PATHS}
    reference = runs["fast", "fast"]
    assert sum(1 for row in reference if len(row) == 9) == STEPS
    assert any(row[8] for row in reference if len(row) == 9), "an episode must be truncated and reset"
    for pair, rows in runs.items():
        assert rows == reference, f"{pair} saw other transitions than (fast, fast)"
        published = results[pair[0]]["published"][servers[pair]]
        assert published == [[row[0], row[5]] for row in rows if len(row) == 9], \
            f"{pair}: the published transitions differ from the responses"

    for (client, server) in servers:
        name = f"sim_{client}_to_{server}"
        expected = f"rclpy wait path: {server}"
        wait_for(lambda name=name, expected=expected: expected in processes.log(name), 10,
                 f"{name} logs '{expected}'")
        assert processes.stop(name) == 0, processes.log(name)


def test_capability_check_rejects_a_too_new_rclpy(monkeypatch):
    from dcur_nodes.transport import waitset

    problem = waitset.capability_problem(version="99.0.0")
    assert problem is not None and "99.0.0" in problem and "known to work" in problem
    assert waitset.version_problem(None) is not None
    assert waitset.version_problem("7.1.5") is None

    monkeypatch.setattr(waitset, "rclpy_version", lambda: "99.0.0")

    class Context:
        def ok(self):
            return True

    for setting, expected in (("", False), ("auto", False), ("0", False)):
        monkeypatch.setattr(waitset, "_status", None)
        monkeypatch.setenv(waitset.ENV_VAR, setting)
        enabled, why = waitset.fast_path_status(Context())
        assert enabled is expected
        assert ("99.0.0" in why) is (setting != "0"), why
    monkeypatch.setattr(waitset, "_status", None)
    monkeypatch.setenv(waitset.ENV_VAR, "1")
    with pytest.raises(waitset.FastPathUnavailable, match=r"99\.0\.0"):
        waitset.fast_path_status(Context())
    monkeypatch.setattr(waitset, "_status", None)
    monkeypatch.setenv(waitset.ENV_VAR, "yes")
    with pytest.raises(ValueError, match=waitset.ENV_VAR):
        waitset.fast_path_status(Context())


def test_run_ready_callbacks_empties_what_is_ready_where_spin_once_takes_one(ros_env):
    """The simulator's serving loop runs the rest of its node between requests: everything ready, so that
    acknowledgements and resend requests on several topics never queue behind a fast client."""
    from dcur_nodes.common import LOSSLESS_QOS
    from dcur_nodes.transport.waitset import run_ready_callbacks
    from std_msgs.msg import UInt64

    from tests.helpers.rosclient import ros_client

    with ros_client("drained") as (node, executor):
        got: dict[str, list[int]] = {"a": [], "b": [], "c": []}
        publishers = []
        for topic, values in got.items():
            node.create_subscription(UInt64, f"drain/{topic}", lambda m, values=values: values.append(m.data),
                                     LOSSLESS_QOS)
            publishers.append(node.create_publisher(UInt64, f"drain/{topic}", LOSSLESS_QOS))
        wait_for(lambda: all(p.get_subscription_count() == 1 for p in publishers), 30, "the readers to match")
        for number in range(5):
            for publisher in publishers:
                publisher.publish(UInt64(data=number))
        time.sleep(0.5)  # all fifteen in the readers' histories
        executor.spin_once(timeout_sec=0)
        assert sum(len(values) for values in got.values()) == 1
        assert run_ready_callbacks(executor) == 14
        assert got == {topic: list(range(5)) for topic in got}
        assert run_ready_callbacks(executor) == 0
