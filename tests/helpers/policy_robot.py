"""A plain rclpy program that plays the robot for policy nodes: a gymnasium env on standard topics.

    python -m tests.helpers.policy_robot --env Pendulum-v1 --seed 10000 --out result.json \
        --drive /t/torch [--watch /t/onnx ...]

Each step it publishes the env's observation (std_msgs/Float64MultiArray) on `NS/observation` of
every namespace, waits for one action from each on `NS/action`, and steps the env with the action
of the `--drive` namespace. The `--watch` nodes see the same observations; their actions are only
recorded. One episode, to termination, truncation or --max-steps; the JSON result holds the
observations, every namespace's actions, the rewards and the return.

It uses no dcur code: only rclpy, std_msgs, numpy and gymnasium, as a robot's driver would.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import gymnasium as gym
import numpy as np
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray

QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class Robot:
    def __init__(self, node, namespaces: list[str]) -> None:
        self.node = node
        self.namespaces = namespaces
        self.inbox: dict[str, list[list[float]]] = {ns: [] for ns in namespaces}
        self.publishers = {ns: node.create_publisher(Float64MultiArray, f"{ns}/observation", QOS)
                           for ns in namespaces}
        self.subscriptions = [node.create_subscription(Float64MultiArray, f"{ns}/action",
                                                       self._receiver(ns), QOS) for ns in namespaces]

    def _receiver(self, ns: str):
        return lambda msg: self.inbox[ns].append(list(msg.data))

    def publish(self, obs: np.ndarray) -> None:
        msg = Float64MultiArray()
        msg.data = [float(x) for x in obs]
        for publisher in self.publishers.values():
            publisher.publish(msg)

    def spin_until(self, done, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() > deadline:
                raise TimeoutError(what)
            rclpy.spin_once(self.node, timeout_sec=0.01)

    def handshake(self, obs: np.ndarray, timeout: float) -> None:
        """Publish the first observation until every node has answered, then let stragglers arrive.

        A message published before the node's reader has matched is lost, so the first one is sent
        again; every answer to it is the same action (the policy is deterministic), and the extra
        answers are drained before the episode counts anything.
        """
        deadline = time.monotonic() + timeout
        while not all(self.inbox.values()):
            if time.monotonic() > deadline:
                silent = [ns for ns, got in self.inbox.items() if not got]
                raise TimeoutError(f"no action from {silent}")
            self.publish(obs)
            end = time.monotonic() + 0.2
            while time.monotonic() < end and not all(self.inbox.values()):
                rclpy.spin_once(self.node, timeout_sec=0.01)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.01)
        for got in self.inbox.values():
            got.clear()

    def act(self, obs: np.ndarray, timeout: float) -> dict[str, list[float]]:
        self.publish(obs)
        self.spin_until(lambda: all(self.inbox.values()), timeout, "an action for every observation")
        actions = {}
        for ns, got in self.inbox.items():
            if len(got) != 1:
                raise RuntimeError(f"{ns} answered one observation {len(got)} times")
            actions[ns] = got.pop()
        return actions


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--env", default="Pendulum-v1")
    parser.add_argument("--seed", type=int, required=True, help="the env's first reset seed")
    parser.add_argument("--max-steps", type=int, default=1000)
    parser.add_argument("--drive", required=True, help="namespace whose actions step the env")
    parser.add_argument("--watch", action="append", default=[], help="namespaces that only see it")
    parser.add_argument("--timeout", type=float, default=60.0)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()

    rclpy.init()
    node = rclpy.create_node("robot")
    robot = Robot(node, [args.drive, *args.watch])
    env = gym.make(args.env)
    obs, _ = env.reset(seed=args.seed)
    obs = np.asarray(obs, dtype=np.float64).ravel()
    record = {"observations": [], "actions": {ns: [] for ns in robot.namespaces}, "rewards": []}
    try:
        robot.handshake(obs, args.timeout)
        for _ in range(args.max_steps):
            actions = robot.act(obs, args.timeout)
            record["observations"].append(obs.tolist())
            for ns, action in actions.items():
                record["actions"][ns].append(action)
            action = np.asarray(actions[args.drive], dtype=np.float64)
            obs, reward, terminated, truncated, _ = env.step(action)
            obs = np.asarray(obs, dtype=np.float64).ravel()
            record["rewards"].append(float(reward))
            if terminated or truncated:
                break
    finally:
        env.close()
        node.destroy_node()
        rclpy.try_shutdown()
    # The same sum, in the same order, as dcur's test episodes (evaluation.evaluate).
    episode_return = 0.0
    for reward in record["rewards"]:
        episode_return += reward
    record["return"] = episode_return
    with open(args.out, "w") as out:
        json.dump(record, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
