"""The policy node: a trained policy on a robot's topics, with standard messages.

For every observation on `observation` (std_msgs/Float64MultiArray by default, one value per
observation component) it publishes the policy's action on `action`, clipped to the action
bounds. Both names are relative: they resolve in the node's namespace
(`--ros-args -r __ns:=/robot1`), and parameters rename them for a robot's own topics.
Parameters: see `dcur node policy --help` (`dcur_ros.launch.nodes.POLICY`).

It runs an exported ONNX file with onnxruntime, without ever importing torch (so a robot
computer needs only onnxruntime), or a TorchScript export, a policy.pt or a run directory with
torch (`dcur_ros.deploy.runtime`). An observation of the wrong size, or not finite, is refused
with a logged error and nothing is published for it; the node keeps running.

With a robot spec (parameter `robot`, see `dcur_ros.robot`) it runs on that robot's own topics,
the ones a teacher learned on: observations from its JointState (positions, then velocities, in
the spec's joint order) or Float64MultiArray topic, actions to its action topic, within its
bounds.
"""

from __future__ import annotations

import array
import sys

import rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float32MultiArray, Float64MultiArray

from dcur_nodes.common import StopFlag, declare_parameters, refuse_undeclared, require, run_node, shutdown_ros
from dcur_ros.deploy.runtime import Controller, InvalidObservation, open_policy
from dcur_ros.errors import DcurError
from dcur_ros.launch.nodes import POLICY
from dcur_ros.robot import full_name, joint_observation, load_robot_spec

MESSAGE_TYPES = {"std_msgs/Float64MultiArray": (Float64MultiArray, "d"),
                 "std_msgs/Float32MultiArray": (Float32MultiArray, "f")}
RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}


def _choice(value: str, choices: dict, name: str) -> object:
    key = str(value).strip()
    for alias in (key, key.replace("/msg/", "/")):  # std_msgs/msg/Float64MultiArray works too
        if alias in choices:
            return choices[alias]
    raise DcurError(f"parameter {name} is one of {', '.join(choices)}, got {value!r}")


class PolicyNode(Node):
    def __init__(self) -> None:
        super().__init__("policy")
        values = declare_parameters(self, POLICY.parameters)
        refuse_undeclared(self)
        if values["depth"] < 1:
            raise DcurError(f"parameter depth must be at least 1, got {values['depth']}")
        policy = open_policy(require(values, "policy", "policy"), values["backend"], values["threads"])
        low, high = values["action_low"], values["action_high"]
        observation_topic, action_topic = values["observation_topic"], values["action_topic"]
        self.joints: tuple[str, ...] = ()
        if values["robot"]:
            robot = load_robot_spec(values["robot"])
            observation_topic = full_name(robot.namespace, robot.observation)
            action_topic = full_name(robot.namespace, robot.action)
            joint_state = robot.observation_type == "sensor_msgs/JointState"
            observation_type = JointState if joint_state else Float64MultiArray
            action_type, self.typecode = Float64MultiArray, "d"
            self.joints = robot.joints
            low = list(robot.action_low) if low is None else low
            high = list(robot.action_high) if high is None else high
        else:
            action_type, self.typecode = _choice(values["message_type"], MESSAGE_TYPES, "message_type")
            observation_type = action_type
        self.controller = Controller(policy, low, high)
        self.message_type = action_type
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(values["depth"]),
                         reliability=_choice(values["reliability"], RELIABILITY, "reliability"))
        self.publisher = self.create_publisher(action_type, action_topic, qos)
        self.subscription = self.create_subscription(observation_type, observation_topic,
                                                     self.on_observation, qos)
        self.refused = 0
        self.get_logger().info(f"policy ready: {values['policy']} ({self.controller.describe()}); "
                               f"{self.subscription.topic_name} -> {self.publisher.topic_name}")

    def on_observation(self, msg: Float64MultiArray | JointState) -> None:
        if self.joints:
            observation = joint_observation(msg.name, msg.position, msg.velocity, self.joints)
            if observation is None:
                self.get_logger().error(f"refused a JointState without the joints {list(self.joints)} (or "
                                        "their velocities); no action published", throttle_duration_sec=1.0)
                return
        else:
            observation = msg.data
        try:
            action = self.controller.act(observation)
        except InvalidObservation as exc:
            self.refused += 1
            # Throttled: a driver sending the wrong size at its control rate would flood the log.
            self.get_logger().error(f"refused observation ({self.refused} so far): {exc}; "
                                    "no action published", throttle_duration_sec=1.0)
            return
        out = self.message_type()
        out.data = array.array(self.typecode, action.tolist())
        self.publisher.publish(out)


def main(args: list[str] | None = None) -> int:
    """`python -m dcur_nodes.policy --ros-args ...` (or `ros2 run dcur_nodes policy`, `dcur-policy`)."""
    def body(stop: StopFlag) -> None:
        node = None
        try:
            node = PolicyNode()
            executor = rclpy.executors.SingleThreadedExecutor()
            executor.add_node(node)
            stop.defer()
            while not stop:
                executor.spin_once(timeout_sec=0.1)
        finally:
            shutdown_ros(node)

    return run_node("policy", body, args)


if __name__ == "__main__":
    sys.exit(main())
