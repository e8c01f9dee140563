"""A simulator node seen through the `EnvPort` interface, so the loops of `dcur_ros`
drive it exactly as they drive an in-process `Simulator`.

Calls wait with a `spin_once` loop on the caller's executor: the notes measured
~2.4k round trips/s that way, against ~80/s with `spin_until_future_complete`.
"""

from __future__ import annotations

import time

import numpy as np
import rclpy
from rclpy.node import Node

from dcur_interfaces.srv import DescribeEnv, ResetEnv, StepEnv
from dcur_ros.errors import DcurError, InvalidAction, NodeDied
from dcur_ros.transitions import EnvSpec, Transition
from nodes.common import StopFlag, transition_from_msg

SERVICE_WAIT_S = 60.0


class SimulatorClient:
    """`EnvPort` over a simulator node's services (training or test environment)."""

    def __init__(self, node: Node, executor: rclpy.executors.Executor, stop: StopFlag,
                 prefix: str = "/dcur", evaluation: bool = False, call_timeout_s: float = 30.0) -> None:
        self.node = node
        self.executor = executor
        self.stop = stop
        self.call_timeout_s = call_timeout_s
        base = f"{prefix.rstrip('/')}/sim"
        env_base = f"{base}/eval" if evaluation else base
        self.name = f"simulator ({env_base})"
        self._describe = node.create_client(DescribeEnv, f"{base}/describe")
        self._reset = node.create_client(ResetEnv, f"{env_base}/reset")
        self._step = node.create_client(StepEnv, f"{env_base}/step")
        for client in (self._describe, self._reset, self._step):
            if not client.wait_for_service(timeout_sec=SERVICE_WAIT_S):
                raise NodeDied(f"{self.name}: service {client.srv_name} not found in {SERVICE_WAIT_S:.0f} s")
        self.spec = self.describe_spec()

    def _call(self, client, request):
        future = client.call_async(request)
        spin_once = self.executor.spin_once
        deadline = time.monotonic() + self.call_timeout_s
        while not future.done():
            if self.stop:
                raise KeyboardInterrupt
            spin_once(timeout_sec=0.01)
            if not future.done() and time.monotonic() > deadline:
                if not client.service_is_ready():
                    raise NodeDied(f"{self.name} stopped: {client.srv_name} is gone")
                raise NodeDied(f"{self.name}: no answer from {client.srv_name} in {self.call_timeout_s:.0f} s")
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
