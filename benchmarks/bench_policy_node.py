"""Latency of the policy node, observation in to action out over loopback: torch and ONNX side by side.

Two policy nodes run the same policy at once, one with the torch backend (the run's policy.pt) and
one with the ONNX backend (its `dcur export`, onnxruntime, no torch). This process plays the
robot: it publishes an observation (std_msgs/Float64MultiArray) to one node and times until that
node's action arrives, alternating between the nodes so the machine's noise hits both, one
observation in flight at a time. Each row is one backend: the round trips' median and p99, and
the median of the backend's `act` alone in this process (the part of the round trip that is
the network itself).

The policy comes from --run (any run directory) or, by default, a real TD3 teacher of one short
epoch on Hopper-v5 with the default 256x256 networks (the weights' values do not change the
latency, their sizes do).

    PYTHONPATH=. .venv/bin/python benchmarks/bench_policy_node.py [--run RUN_DIR] [--round-trips 2000]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchkit import ROOT, bench_environment, print_table_row, run_dcur

BACKENDS = ("torch", "onnx")
MEASURES = "policy node latency, observation in to action out over loopback, Hopper-v5 TD3 256x256"
BACKEND_NAMES = {"torch": "torch", "onnx": "ONNX"}


def make_run(work: Path, env: dict[str, str]) -> Path:
    out = work / "teacher"
    run_dcur("teach", ["--in-process", "--env", "Hopper-v5", "--algo", "td3", "--seed", "0", "--epochs", "1",
                       "--steps-per-epoch", "300", "--set", "start_steps=100", "--set", "update_after=100",
                       "--set", "num_test_episodes=1", "--no-tensorboard"], out, env)
    return out


def start_node(name: str, policy: Path, backend: str, env: dict[str, str], log: Path) -> subprocess.Popen:
    argv = [sys.executable, "-m", "dcur_nodes.policy", "--ros-args", "-r", f"__ns:=/bench/{name}",
            "-p", f"policy:={policy}", "-p", f"backend:={backend}"]
    with open(log, "w") as out:
        return subprocess.Popen(argv, env=env, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)


def act_latency(policy: Path, backend: str, observations: np.ndarray) -> float:
    """The median seconds of one `act` call of `backend` in this process."""
    from dcur_ros.deploy.runtime import open_policy

    runtime = open_policy(policy, backend)
    for obs in observations[:50]:
        runtime.act(obs)
    times = []
    for obs in observations:
        start = time.perf_counter()
        runtime.act(obs)
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def round_trips(policies: dict[str, Path], obs_dim: int, count: int, env: dict[str, str],
                work: Path) -> dict[str, np.ndarray]:
    """Seconds from publish to the action's arrival, per backend, alternating between the nodes."""
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray

    nodes = {name: start_node(name, policies[name], name, env, work / f"{name}.log") for name in BACKENDS}
    rclpy.init()
    client = rclpy.create_node("bench_robot")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    inbox: dict[str, list[float]] = {name: [] for name in BACKENDS}
    publishers = {name: client.create_publisher(Float64MultiArray, f"/bench/{name}/observation", qos)
                  for name in BACKENDS}
    for name in BACKENDS:
        client.create_subscription(Float64MultiArray, f"/bench/{name}/action",
                                   lambda _msg, name=name: inbox[name].append(time.perf_counter()), qos)
    try:
        deadline = time.monotonic() + 180
        while not all(publishers[n].get_subscription_count() and client.count_publishers(f"/bench/{n}/action")
                      for n in BACKENDS):
            if time.monotonic() > deadline or any(p.poll() is not None for p in nodes.values()):
                raise SystemExit("the policy nodes did not come up; see " + str(work))
            rclpy.spin_once(client, timeout_sec=0.1)
        observations = np.random.default_rng(0).standard_normal((count + 100, obs_dim))
        times: dict[str, list[float]] = {name: [] for name in BACKENDS}
        for i, obs in enumerate(observations):
            for name in BACKENDS if i % 2 == 0 else reversed(BACKENDS):
                msg = Float64MultiArray(data=obs.tolist())
                inbox[name].clear()
                start = time.perf_counter()
                publishers[name].publish(msg)
                limit = start + 10.0
                while not inbox[name]:
                    if time.perf_counter() > limit:  # a lost first message while matching: send again
                        publishers[name].publish(msg)
                        limit = time.perf_counter() + 10.0
                    rclpy.spin_once(client, timeout_sec=0.01)
                if i >= 100:  # the first round trips warm caches and allocators
                    times[name].append(inbox[name][0] - start)
        return {name: np.asarray(values) for name, values in times.items()}
    finally:
        client.destroy_node()
        rclpy.try_shutdown()
        for process in nodes.values():
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGINT)
            process.wait(timeout=20)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path, default=None, help="the run whose policy to serve (default: a "
                        "short TD3 teacher on Hopper-v5, made here)")
    parser.add_argument("--round-trips", type=int, default=2000, help="timed round trips per backend")
    args = parser.parse_args()
    env = bench_environment()
    with tempfile.TemporaryDirectory(prefix="bench_policy_") as tmp:
        work = Path(tmp)
        run = args.run or make_run(work, env)
        onnx_file = work / "policy.onnx"
        run_dcur("export", [str(run)], onnx_file, env)
        from dcur_ros.deploy.runtime import open_policy

        info = open_policy(onnx_file).info
        policies = {"torch": run, "onnx": onnx_file}
        latencies = round_trips(policies, info.observation_dim, args.round_trips, env, work)
        observations = np.random.default_rng(1).standard_normal((2000, info.observation_dim))
        print(f"policy node latency, observation in to action out over loopback: {info.algo} on "
              f"{info.env_id} (observation {info.observation_dim}, action {info.action_dim}); "
              f"{args.round_trips} round trips per backend, alternating")
        print(f"{'backend':<8} {'median ms':>10} {'p99 ms':>8} {'mean ms':>8} {'act alone ms':>13}")
        round_trip, network = [], []
        for name in BACKENDS:
            values = latencies[name] * 1e3
            alone = act_latency(policies[name], name, observations) * 1e3
            round_trip.append(f"{BACKEND_NAMES[name]} {np.median(values):.2f} / "
                              f"{np.percentile(values, 99):.2f} ms")
            network.append(f"{alone:.2f} ({BACKEND_NAMES[name]})")
            print(f"{name:<8} {np.median(values):>10.3f} {np.percentile(values, 99):>8.3f} "
                  f"{values.mean():>8.3f} {alone:>13.3f}")
        print_table_row("bench_policy_node", MEASURES,
                        f"median / p99: {'; '.join(round_trip)}; the network alone "
                        f"{' and '.join(network)} ms "
                        f"({info.algo} on {info.env_id}, {args.round_trips} round trips per backend)")


if __name__ == "__main__":
    main()
