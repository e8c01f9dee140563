#!/usr/bin/env python3
"""A stand-in robot on standard ROS 2 messages only: a MuJoCo env that steps once per action.

It knows nothing of dcur. In its namespace it subscribes `action` (std_msgs/Float64MultiArray),
steps the environment once per action, and publishes the result: `observation`
(std_msgs/Float64MultiArray, the env's observation) or `joint_states` (sensor_msgs/JointState,
every 1-dof joint's position and velocity, stamped), then `reward` (std_msgs/Float64) and `done`
(std_msgs/Bool, the env's termination). `reset` (std_srvs/Trigger) starts an episode and
publishes its first observation before it answers. The first reset seeds the env with --seed.

    python examples/standard_robot.py --env Reacher-v5 --seed 0 --ros-args -r __ns:=/robot1
"""

from __future__ import annotations

import argparse
import sys

import gymnasium
import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64, Float64MultiArray
from std_srvs.srv import Trigger

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                 durability=DurabilityPolicy.VOLATILE)


class StandardRobot(Node):
    def __init__(self, env_id: str, seed: int, joint_states: bool) -> None:
        super().__init__("standard_robot")
        self.env = gymnasium.make(env_id)
        self.seed: int | None = seed
        self.in_episode = False
        self.joint_states = joint_states
        model = self.env.unwrapped.model
        import mujoco

        one_dof = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
        self.joints = [(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j), model.jnt_qposadr[j],
                        model.jnt_dofadr[j]) for j in range(model.njnt) if int(model.jnt_type[j]) in one_dof]
        if joint_states:
            self.observation_pub = self.create_publisher(JointState, "joint_states", QOS)
        else:
            self.observation_pub = self.create_publisher(Float64MultiArray, "observation", QOS)
        self.reward_pub = self.create_publisher(Float64, "reward", QOS)
        self.done_pub = self.create_publisher(Bool, "done", QOS)
        self.create_subscription(Float64MultiArray, "action", self.on_action, QOS)
        self.create_service(Trigger, "reset", self.on_reset)
        self.get_logger().info(f"{env_id} (seed {seed}) in {self.get_namespace()}: "
                               f"{'joint_states' if joint_states else 'observation'}, reward, done; reset")

    def publish_observation(self, observation: np.ndarray) -> None:
        if not self.joint_states:
            self.observation_pub.publish(Float64MultiArray(data=np.asarray(observation, np.float64).tolist()))
            return
        data = self.env.unwrapped.data
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = [name for name, _, _ in self.joints]
        msg.position = [float(data.qpos[q]) for _, q, _ in self.joints]
        msg.velocity = [float(data.qvel[v]) for _, _, v in self.joints]
        self.observation_pub.publish(msg)

    def on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        observation, _ = self.env.reset(seed=self.seed)
        self.seed = None
        self.in_episode = True
        self.publish_observation(observation)
        response.success = True
        return response

    def on_action(self, msg: Float64MultiArray) -> None:
        if not self.in_episode:
            self.get_logger().warning("an action before the first reset: ignored")
            return
        observation, reward, terminated, truncated, _ = self.env.step(np.asarray(msg.data, dtype=np.float64))
        self.in_episode = not (terminated or truncated)
        self.reward_pub.publish(Float64(data=float(reward)))
        self.done_pub.publish(Bool(data=bool(terminated)))
        self.publish_observation(observation)


def main(args: list[str] | None = None) -> int:
    argv = sys.argv[1:] if args is None else args
    ros_args = rclpy.utilities.remove_ros_args(["standard_robot", *argv])[1:]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="Reacher-v5", help="a gymnasium MuJoCo env id")
    parser.add_argument("--seed", type=int, default=0, help="the seed of the first reset")
    parser.add_argument("--joint-states", action="store_true",
                        help="publish sensor_msgs/JointState on joint_states instead of the observation")
    options = parser.parse_args(ros_args)
    rclpy.init(args=["standard_robot", *argv])
    node = StandardRobot(options.env, options.seed, options.joint_states)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
