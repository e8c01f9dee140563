"""A robot on standard ROS 2 messages as a gymnasium environment (`RobotEnv`), described by a RobotSpec.

Each step publishes the action (`std_msgs/Float64MultiArray`, clipped into the bounds) and
waits for the next observation: for `sensor_msgs/JointState`, the first stamped at or after the
action was sent; for `std_msgs/Float64MultiArray`, which has no stamp, the first to arrive
after it. Against a simulator that steps once per action this is exact. With a control rate
it holds a fixed period instead and takes the latest observation, for a robot that runs in
real time (not exact). The reward and the termination come from the spec's function, or from
the first `reward` and `done` messages after the action. An episode starts with the reset
service, then the first observation after its answer.

The environment has a node of its own, spun on a thread of its own, so the simulator node can
step it from inside a service callback without waiting on its own executor.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64, Float64MultiArray
from std_srvs.srv import Empty, Trigger

from dcur_ros.robot import RobotSpec, RobotSpecError, RobotTimeout, call_reward, joint_observation

STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
"""Reliable, and deep enough that no step's message is pushed out before it is read."""

MATCH_POLL_S = 0.05


class _Stream:
    """The messages of one topic as they arrive, counted, so a step can ask for the first after a mark."""

    def __init__(self, condition: threading.Condition) -> None:
        self.condition = condition
        self.count = 0
        self.latest: Any = None
        self.items: dict[int, Any] = {}

    def add(self, value: Any) -> None:
        with self.condition:
            self.items[self.count] = value
            self.items.pop(self.count - STREAM_QOS.depth, None)
            self.count += 1
            self.latest = value
            self.condition.notify_all()


class RobotEnv(gymnasium.Env):
    """The robot a RobotSpec describes, as a gymnasium environment (observations and actions float64)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, robot: RobotSpec, node_name: str = "robot") -> None:
        self.robot = robot
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (robot.dim,), np.float64)
        self.action_space = gymnasium.spaces.Box(np.asarray(robot.action_low), np.asarray(robot.action_high),
                                                 dtype=np.float64)
        self._reward_function = robot.reward()
        self._condition = threading.Condition()
        self._observations = _Stream(self._condition)
        self._rewards = _Stream(self._condition)
        self._dones = _Stream(self._condition)
        # Not the process's --ros-args: its `-r __ns:=` puts the run's nodes in the run's namespace,
        # and the robot's topics are in the robot's.
        self._node = Node(node_name, namespace=robot.namespace, use_global_arguments=False)
        self._clock = self._node.get_clock()
        self._action_pub = self._node.create_publisher(Float64MultiArray, robot.action, STREAM_QOS)
        joint_state = robot.observation_type == "sensor_msgs/JointState"
        self._observation_sub = self._node.create_subscription(
            JointState if joint_state else Float64MultiArray, robot.observation,
            self._on_joint_state if joint_state else self._on_array, STREAM_QOS)
        self._subscriptions = [self._observation_sub]
        if robot.reward_topic:
            self._subscriptions.append(self._node.create_subscription(
                Float64, robot.reward_topic, lambda m: self._rewards.add(float(m.data)), STREAM_QOS))
            self._subscriptions.append(self._node.create_subscription(
                Bool, robot.done_topic, lambda m: self._dones.add(bool(m.data)), STREAM_QOS))
        self._reset_type = Trigger if robot.reset_type == "std_srvs/Trigger" else Empty
        self._reset_client = self._node.create_client(self._reset_type, robot.reset)
        self._executor = SingleThreadedExecutor(context=self._node.context)
        self._executor.add_node(self._node)
        self._spinner = threading.Thread(target=self._spin, name=f"{node_name}-spin", daemon=True)
        self._spinner.start()
        self._connected = False
        self._previous: np.ndarray | None = None
        self._period = 1.0 / robot.control_rate if robot.control_rate > 0 else 0.0
        self._next_tick = 0.0

    def _spin(self) -> None:
        with contextlib.suppress(Exception):  # the context shut down under it: the process is ending
            self._executor.spin()

    def _name(self, entity: Any) -> str:
        """Give the full name of a topic or service, for messages."""
        topic = getattr(entity, "topic_name", None)
        return topic if topic else self._node.resolve_service_name(entity.srv_name)

    def _on_array(self, msg: Float64MultiArray) -> None:
        self._observations.add((None, np.asarray(msg.data, dtype=np.float64)))

    def _on_joint_state(self, msg: JointState) -> None:
        observation = joint_observation(msg.name, msg.position, msg.velocity, self.robot.joints)
        if observation is not None:
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            self._observations.add((stamp, observation))

    def _wait(self, ready: Callable[[], bool], what: str) -> None:
        deadline = time.monotonic() + self.robot.timeout
        with self._condition:
            while not ready():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise RobotTimeout(f"robot {self.robot.name}: {what} went silent "
                                       f"for {self.robot.timeout:g} s")
                self._condition.wait(min(left, MATCH_POLL_S * 4))

    def _connect(self) -> None:
        """Wait until the robot's reset service, its topics and our action's reader are all there."""
        deadline = time.monotonic() + self.robot.timeout
        waiting: list[tuple[str, Callable[[], bool]]] = [
            (f"reset service {self._name(self._reset_client)}", self._reset_client.service_is_ready),
            (f"reader of {self._name(self._action_pub)}",
             lambda: self._action_pub.get_subscription_count() > 0),
            *((f"publisher of {self._name(s)}", lambda s=s: s.get_publisher_count() > 0)
              for s in self._subscriptions),
        ]
        for what, ready in waiting:
            while not ready():
                if time.monotonic() > deadline:
                    raise RobotTimeout(f"robot {self.robot.name}: no {what} after {self.robot.timeout:g} s")
                time.sleep(MATCH_POLL_S)
        self._connected = True

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if not self._connected:
            self._connect()
        with self._condition:
            mark = self._observations.count
        future = self._reset_client.call_async(self._reset_type.Request())
        self._wait(future.done, f"the reset service {self._name(self._reset_client)}")
        response = future.result()
        if isinstance(response, Trigger.Response) and not response.success:
            raise RobotSpecError(f"robot {self.robot.name}: reset refused: {response.message}")
        self._wait(lambda: self._observations.count > mark,
                   f"{self._name(self._observation_sub)} (after the reset)")
        with self._condition:
            _, observation = self._observations.latest
            self._rewards_read, self._dones_read = self._rewards.count, self._dones.count
        self._previous = self._checked(observation)
        self._next_tick = time.monotonic() + self._period
        return self._previous.copy(), {}

    def _checked(self, observation: np.ndarray) -> np.ndarray:
        if observation.shape != (self.robot.dim,):
            raise RobotSpecError(f"robot {self.robot.name}: {self._name(self._observation_sub)} has "
                                 f"{observation.size} values, the spec says {self.robot.dim}")
        return observation

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._previous is None:
            raise gymnasium.error.ResetNeeded("reset the robot before stepping it")
        action = np.clip(np.asarray(action, dtype=np.float64), self.action_space.low, self.action_space.high)
        with self._condition:
            mark = self._observations.count
        sent = self._clock.now().nanoseconds
        self._action_pub.publish(Float64MultiArray(data=action.tolist()))
        observation = self._next_observation(mark, sent)
        if self._reward_function is not None:
            reward, terminated = call_reward(self._reward_function, self._previous, action, observation)
        else:
            reward = float(self._read(self._rewards, "_rewards_read", self.robot.reward_topic))
            terminated = bool(self._read(self._dones, "_dones_read", self.robot.done_topic))
        self._previous = observation
        return observation.copy(), reward, terminated, False, {}

    def _next_observation(self, mark: int, sent_ns: int) -> np.ndarray:
        topic = self._name(self._observation_sub)
        if self._period:
            time.sleep(max(0.0, self._next_tick - time.monotonic()))
            self._next_tick = max(self._next_tick + self._period, time.monotonic())
            with self._condition:
                _, observation = self._observations.latest
            return self._checked(observation)

        first = [mark]

        def arrived() -> bool:
            while self._observations.count > first[0]:
                stamp, _ = self._observations.items[first[0]]
                if stamp is None or stamp >= sent_ns:
                    return True
                first[0] += 1  # a JointState stamped before the action
            return False

        self._wait(arrived, f"{topic} (after an action on {self._name(self._action_pub)})")
        with self._condition:
            _, observation = self._observations.items[first[0]]
        return self._checked(observation)

    def _read(self, stream: _Stream, counter: str, topic: str) -> Any:
        position = getattr(self, counter)
        self._wait(lambda: stream.count > position,
                   f"{self._node.resolve_topic_name(topic)} (after an action)")
        with self._condition:
            value = stream.items[position]
        setattr(self, counter, position + 1)
        return value

    def close(self) -> None:
        self._executor.shutdown(timeout_sec=2.0)
        self._spinner.join(timeout=2.0)
        if rclpy.ok(context=self._node.context):
            self._node.destroy_node()
