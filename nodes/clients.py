"""A simulator node seen through the `EnvPort` interface, so the loops of `dcur_ros`
drive it exactly as they drive an in-process `Simulator`.

A call waits on a small wait set that holds only its own client and takes the
response itself, instead of spinning the caller's executor: `executor.spin_once`
rebuilds a wait set over every entity of the node (parameter services, all clients,
subscriptions) and a timeout timer on every call, and schedules the future's done
callback as a task for a second spin, which made it most of a round trip's cost.
Other callbacks of the node run whenever its executor spins next (all of its
subscriptions are reliable and keep their messages until then).
"""

from __future__ import annotations

import time

import numpy as np
import rclpy
from dcur_interfaces.srv import DescribeEnv, ResetEnv, StepEnv
from dcur_nodes.common import StopFlag, transition_from_msg
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from dcur_ros.errors import DcurError, InvalidAction, NodeDied
from dcur_ros.transitions import EnvSpec, Transition

SERVICE_WAIT_S = 60.0
WAIT_SLICE_NS = 10_000_000
"""How long one wait for a response lasts before the stop flag and deadline are checked."""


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
        self._wait_sets: dict = {}
        for client in (self._describe, self._reset, self._step):
            if not client.wait_for_service(timeout_sec=SERVICE_WAIT_S):
                raise NodeDied(f"{self.name}: service {client.srv_name} not found in {SERVICE_WAIT_S:.0f} s")
        self.spec = self.describe_spec()

    def _call(self, client, request):
        future = client.call_async(request)
        if not future.done():
            self._wait_for(client, future)
        result = future.result()
        if result is None:
            raise NodeDied(f"{self.name}: {client.srv_name} failed: {future.exception()}")
        return result

    def _wait_for(self, client, future) -> None:
        """Wait for `client`'s responses until `future` is done, taking them as the executor would."""
        wait_set = self._wait_sets.get(client)
        if wait_set is None:
            wait_set = _rclpy.WaitSet(0, 0, 0, 1, 0, 0, self.node.context.handle)
            self._wait_sets[client] = wait_set
        handle = client.handle
        response_type = client.srv_type.Response
        context_handle = self.node.context.handle
        deadline = time.monotonic() + self.call_timeout_s
        while not future.done():
            if self.stop:
                raise KeyboardInterrupt
            with context_handle, handle:
                wait_set.clear_entities()
                wait_set.add_client(handle)
                wait_set.wait(WAIT_SLICE_NS)
                header, response = (handle.take_response(response_type)
                                    if wait_set.is_ready("client", 0) else (None, None))
            if header is not None:
                try:
                    answered = client.get_pending_request(header.request_id.sequence_number)
                except KeyError:
                    pass  # an answer to a request that was given up
                else:
                    answered.set_result(response)
            elif time.monotonic() > deadline:
                if not client.service_is_ready():
                    raise NodeDied(f"{self.name} stopped: {client.srv_name} is gone")
                raise NodeDied(f"{self.name}: no answer from {client.srv_name} "
                               f"in {self.call_timeout_s:.0f} s")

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
