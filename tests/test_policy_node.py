"""The policy node over real rclpy: closed loop with a robot program, refusals, parameters, errors.

Closed loop: for each of a TD3 and a SAC teacher and a BCQ cohort member (tests/helpers/
policy_runs.py), a torch-backend node runs the run's policy.pt and an ONNX-backend node, with
torch made unimportable (tests/helpers/torchless_policy.py), runs its export. A plain rclpy
program (tests/helpers/policy_robot.py) plays the robot: it steps Pendulum-v1 from the seed of
the run's test env, publishes each observation to both nodes and applies the torch node's
action. The TD3 and SAC episodes must return exactly what the run's own deterministic test
episode returned (its test_returns.csv), and every ONNX action must be within 1e-5 of torch's.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rcl_interfaces.srv import DescribeParameters
from std_msgs.msg import Float64MultiArray

from dcur_ros.cli import main as dcur
from dcur_ros.deploy.policy import compare_actions, load_policy, torch_actions
from dcur_ros.results.runlog import read_test_returns
from tests.helpers.policy_runs import TEST_ENV_SEED, tiny_runs
from tests.helpers.project import ROOT
from tests.helpers.rosclient import call, ros_client, spin_for, wait_for

pytestmark = pytest.mark.timeout(300)
TOLERANCE = 1e-5
ALGOS = ("td3", "sac", "bcq")


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return tiny_runs(tmp_path_factory.getbasetemp() / "policy_runs")


def _export(run: Path, out: Path) -> Path:
    assert dcur(["export", str(run), "--out", str(out)]) == 0
    return out


def _torchless_node(processes, name: str, namespace: str, *params: str) -> subprocess.Popen:
    ros_params = [arg for param in params for arg in ("-p", param)]
    return processes.start(name, [sys.executable, "-m", "tests.helpers.torchless_policy", "--ros-args",
                                  "-r", f"__ns:={namespace}", *ros_params])


def test_closed_loop_with_a_robot_program(runs, processes, tmp_path):
    for algo in ALGOS:
        onnx_file = _export(runs[algo], tmp_path / f"{algo}.onnx")
        processes.dcur(f"{algo}_torch", "node", "policy", "--policy", str(runs[algo]),
                       "--namespace", f"/loop/{algo}/torch")
        _torchless_node(processes, f"{algo}_onnx", f"/loop/{algo}/onnx", f"policy:={onnx_file}")
    robots = {algo: processes.start(f"{algo}_robot", [
        sys.executable, "-m", "tests.helpers.policy_robot", "--seed", str(TEST_ENV_SEED), "--drive",
        f"/loop/{algo}/torch", "--watch", f"/loop/{algo}/onnx", "--timeout", "150",
        "--out", str(tmp_path / f"{algo}.json")]) for algo in ALGOS}
    for algo, robot in robots.items():
        assert robot.wait(timeout=240) == 0, processes.log(f"{algo}_robot")[-3000:]

    for algo in ALGOS:
        record = json.loads((tmp_path / f"{algo}.json").read_text())
        observations = np.asarray(record["observations"], dtype=np.float32)
        torch_node = np.asarray(record["actions"][f"/loop/{algo}/torch"])
        onnx_node = np.asarray(record["actions"][f"/loop/{algo}/onnx"])
        assert len(record["rewards"]) == 200  # Pendulum's whole episode
        module = load_policy(runs[algo]).module
        # The torch node computes the exported module, in a batch of one: bit for bit what
        # the agent computes.
        assert np.abs(torch_node - torch_actions(module, observations)).max() <= TOLERANCE
        check = compare_actions(module, observations, onnx_node, TOLERANCE)
        assert check.ok, f"{algo}: {check.describe()}"
        if algo != "bcq":
            assert check.ties == 0
            # The run's own deterministic test episode: same policy, same env seed, same return.
            _, returns, lengths = read_test_returns(runs[algo])
            assert (record["return"], len(record["rewards"])) == (returns[0], lengths[0]), algo
            assert np.ptp(torch_node) > 0.1  # the policy does act on what it sees
    for algo in ALGOS:
        processes.stop(f"{algo}_onnx")
        assert "torch imported: False" in processes.log(f"{algo}_onnx")


def test_wrong_observations_are_refused_and_actions_clipped(runs, processes, tmp_path):
    """Relative names from parameters, clip bounds, a refused observation, declared parameters."""
    onnx_file = _export(runs["td3"], tmp_path / "td3.onnx")
    node = _torchless_node(processes, "policy", "/bot", f"policy:={onnx_file}",
                           "observation_topic:=sensors/obs", "action_topic:=cmd",
                           "action_low:=[-0.5]", "action_high:=[0.5]")
    module = load_policy(runs["td3"]).module
    candidates = np.random.default_rng(5).uniform(-3, 3, (400, 3)).astype(np.float32)
    raw = torch_actions(module, candidates)[:, 0]
    # One observation the bounds clip and one they do not.
    chosen = candidates[[int(np.argmax(np.abs(raw))), int(np.argmin(np.abs(raw)))]]
    assert abs(raw).max() > 0.5 > abs(raw).min()

    with ros_client("bot_driver") as (client, executor):
        received: list[list[float]] = []
        publisher = client.create_publisher(Float64MultiArray, "/bot/sensors/obs", 10)
        client.create_subscription(Float64MultiArray, "/bot/cmd", lambda m: received.append(list(m.data)), 10)
        wait_for(lambda: publisher.get_subscription_count() > 0 and client.count_publishers("/bot/cmd") > 0,
                 120, "the policy node's topics")

        publisher.publish(Float64MultiArray(data=[0.1, 0.2, 0.3, 0.4, 0.5]))
        deadline = time.monotonic() + 60
        while "refused observation" not in processes.log("policy") and time.monotonic() < deadline:
            spin_for(executor, 0.1)
        log = processes.log("policy")
        assert "refused observation" in log and "has 5 values" in log and "needs 3" in log, log
        spin_for(executor, 0.5)
        assert received == [] and node.poll() is None

        for obs in chosen:
            publisher.publish(Float64MultiArray(data=obs.astype(np.float64).tolist()))
            count = len(received) + 1
            deadline = time.monotonic() + 30
            while len(received) < count and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
        expected = np.clip(torch_actions(module, chosen), -0.5, 0.5)
        assert np.abs(np.asarray(received) - expected).max() <= TOLERANCE
        assert np.asarray(received)[0, 0] in (-0.5, 0.5)

        describe = client.create_client(DescribeParameters, "/bot/policy/describe_parameters")
        names = ["policy", "action_low", "observation_topic", "backend"]
        answer = call(client, executor, describe, DescribeParameters.Request(names=names))
        for name, descriptor in zip(names, answer.descriptors, strict=True):
            assert descriptor.description and descriptor.read_only, name
    assert node.poll() is None


def test_bad_start_up_is_a_one_line_error(runs, ros_env, tmp_path):
    onnx_file = _export(runs["td3"], tmp_path / "td3.onnx")
    cases = {
        "no policy": ([], "needs the parameter policy"),
        "wrong bounds": ([f"policy:={onnx_file}", "action_low:=[-1.0, -1.0]"], "action_low has 2"),
        "onnx backend for policy.pt": ([f"policy:={runs['td3']}", "backend:=onnx"], "dcur export"),
        "missing file": ([f"policy:={tmp_path / 'none.onnx'}"], "no such"),
    }
    started = {}
    for name, (params, _) in cases.items():
        argv = [sys.executable, "-m", "dcur_nodes.policy", "--ros-args",
                *[arg for param in params for arg in ("-p", param)]]
        started[name] = subprocess.Popen(argv, env=ros_env, cwd=ROOT, text=True, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE)
    for name, process in started.items():
        _, stderr = process.communicate(timeout=120)
        lines = [line for line in stderr.splitlines() if line.strip()]
        assert process.returncode == 2, (name, stderr)
        assert len(lines) == 1 and lines[0].startswith("dcur policy: error:"), (name, stderr)
        assert cases[name][1] in lines[0], (name, lines[0])
