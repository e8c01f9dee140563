"""A simulator node seen through the `EnvPort` interface, so the loops of `dcur_ros`
drive it exactly as they drive an in-process `Simulator`.

A call waits through `dcur_nodes.waitset.ResponseWaiter`: on rclpy versions known to
work, on a small wait set that holds only its own client (taking the response itself)
instead of spinning the caller's executor, whose `spin_once` costs most of a round
trip; otherwise, or with `DCUR_RCLPY_FAST_PATH=0`, by spinning the executor. Other
callbacks of the node run whenever its executor spins next (all of its subscriptions
are reliable and keep their messages until then).
"""

from __future__ import annotations

import time

import numpy as np
import rclpy
from dcur_interfaces.srv import DescribeEnv, ResetEnv, StepEnv
from dcur_nodes.common import StopFlag, transition_from_msg
from dcur_nodes.waitset import ResponseWaiter
from rclpy.node import Node

from dcur_ros.errors import DcurError, InvalidAction, NodeDied
from dcur_ros.transitions import EnvSpec, Transition

SERVICE_WAIT_S = 60.0


class SimulatorClient:
    """`EnvPort` over a simulator node's services (training or test environment)."""

    def __init__(self, node: Node, executor: rclpy.executors.Executor, stop: StopFlag,
                 prefix: str = "", evaluation: bool = False, call_timeout_s: float = 30.0) -> None:
        """Clients of `sim/...` in `node`'s namespace, or of `PREFIX/sim/...` when `prefix` is given."""
        self.node = node
        self.executor = executor
        self.stop = stop
        self.call_timeout_s = call_timeout_s
        base = f"{prefix.rstrip('/')}/sim" if prefix else "sim"
        env_base = f"{base}/eval" if evaluation else base
        self.name = f"simulator ({env_base})"
        self._describe = node.create_client(DescribeEnv, f"{base}/describe")
        self._reset = node.create_client(ResetEnv, f"{env_base}/reset")
        self._step = node.create_client(StepEnv, f"{env_base}/step")
        self._waiter = ResponseWaiter(node, executor)
        self.fast_path = self._waiter.fast
        """Whether responses are taken from a private wait set (see `dcur_nodes.waitset`)."""
        for client in (self._describe, self._reset, self._step):
            if not client.wait_for_service(timeout_sec=SERVICE_WAIT_S):
                raise NodeDied(f"{self.name}: service {client.srv_name} not found in {SERVICE_WAIT_S:.0f} s")
        self.spec = self.describe_spec()

    def _call(self, client, request):
        future = client.call_async(request)
        if not future.done():
            self._waiter.wait(client, future, self.stop, self.call_timeout_s, self.name)
        result = future.result()
        if result is None:
            raise NodeDied(f"{self.name}: {client.srv_name} failed: {future.exception()}")
        return result

    def describe(self) -> DescribeEnv.Response:
        return self._call(self._describe, DescribeEnv.Request())

    def describe_spec(self) -> EnvSpec:
        answer = self.describe()
        return EnvSpec(
            env_id=answer.env_id,
            observation_dim=int(answer.observation_dim),
            action_dim=int(answer.action_dim),
            action_low=tuple(float(x) for x in answer.action_low),
            action_high=tuple(float(x) for x in answer.action_high),
            max_episode_steps=int(answer.max_episode_steps),
        )

    def reset(self) -> np.ndarray:
        answer = self._call(self._reset, ResetEnv.Request(seed=-1))
        if not answer.success:
            raise DcurError(f"{self.name}: reset failed: {answer.error}")
        return np.asarray(answer.observation, dtype=np.float64)

    def step(self, action: np.ndarray) -> Transition:
        request = StepEnv.Request()
        request.action = np.asarray(action, dtype=np.float64)
        answer = self._call(self._step, request)
        if not answer.success:
            raise InvalidAction(f"{self.name}: {answer.error}")
        return transition_from_msg(answer.transition)

    def wait_for_transition_subscribers(self, count: int, timeout_s: float = 60.0) -> None:
        """Block until the training transitions publisher has `count` matched subscribers."""
        deadline = time.monotonic() + timeout_s
        while self.describe().transition_subscribers < count:
            if time.monotonic() > deadline:
                raise NodeDied(f"{self.name}: no logger subscribed to its transitions in {timeout_s:.0f} s")
            self.executor.spin_once(timeout_sec=0.05)
