"""Service clients of the simulator node, seen through the `EnvPort` interface.

The loops of `dcur_ros` drive a simulator node through these exactly as they drive an
in-process `Simulator`. A call waits through `dcur_nodes.transport.waitset.ResponseWaiter`
(a wait set of its own client where rclpy allows, else the executor). Given a
`LoggerWindow` (`flow`), a training client holds each step back until the logger is less
than the window behind. After this process stalled for `RESYNC_AFTER_STALL_S` or more, DDS
may have dropped and rediscovered the simulator, losing a request sent in between; a step
cannot simply be sent again, so the next call first waits for the service to be lost and
found again (`_resync`).
"""

from __future__ import annotations

import array
import time
from typing import Any

import numpy as np
import rclpy
from dcur_interfaces.srv import ActEnv, DescribeEnv, ResetEnv, StepEnv
from rclpy.node import Node

from dcur_nodes.common import StopFlag, transition_from_msg
from dcur_nodes.transport.flow import LoggerWindow, StallWatch
from dcur_nodes.transport.integrity import require_one_server
from dcur_nodes.transport.waitset import ResponseWaiter
from dcur_ros.acting import (
    MAX_SEGMENT_STEPS,
    Segment,
    SegmentResult,
    actor_parameters,
    episode_lengths_after,
    generator_state,
    policy_description,
    set_generator_state,
    set_torch_stream,
    take_steps,
    torch_stream,
)
from dcur_ros.errors import DcurError, InvalidAction, NodeDied
from dcur_ros.messages import batch_from_message, env_spec_from_message
from dcur_ros.transitions import Transition

SERVICE_WAIT_S = 60.0
ACT_GRACE_S = 3.0
"""How long sim/act may lag the other services of a simulator that offers it."""
RESYNC_AFTER_STALL_S = 10.0
"""A stall at least this long makes the next call wait for the service to be rediscovered."""
RESYNC_LOSS_WAIT_S = 3.0
"""How long to wait for DDS to notice that the service is gone (it may never be, after a short stall)."""
RESYNC_SETTLE_S = 1.0
"""After the first answer again, a little longer for the server to match the other response readers."""
RESYNC_PROBE_S = 2.0
"""At start and after a long stall, how long one `describe` waits for its answer before it is asked
again."""


class SimulatorClient:
    """`EnvPort` over a simulator node's services (training or test environment)."""

    def __init__(self, node: Node, executor: rclpy.executors.Executor, stop: StopFlag,
                 prefix: str = "", evaluation: bool = False, call_timeout_s: float = 30.0,
                 flow: LoggerWindow | None = None) -> None:
        """Clients of `sim/...` in `node`'s namespace, or of `PREFIX/sim/...` when `prefix` is given."""
        self.node = node
        self.flow = flow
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
        self._stall_watch = StallWatch.shared()
        self._stalls_seen = self._stall_watch.stalls
        self._last_call = time.monotonic()
        self._resolved: dict[object, str] = {}
        self.fast_path = self._waiter.fast
        """Whether responses are taken from a private wait set (see `dcur_nodes.transport.waitset`)."""
        for client in (self._describe, self._reset, self._step):
            if not client.wait_for_service(timeout_sec=SERVICE_WAIT_S):
                raise NodeDied(f"{self.name}: service {client.srv_name} not found in {SERVICE_WAIT_S:.0f} s")
        for client in (self._describe, self._reset, self._step):
            require_one_server(node, client.srv_name, self.name)
        self.spec = env_spec_from_message(self._answered_again())

    def _resync(self, client) -> None:
        """After a long stall of this process, wait until `client`'s service was lost and found again."""
        watch = self._stall_watch
        idle = time.monotonic() - self._last_call
        if watch.stalls == self._stalls_seen and idle > RESYNC_AFTER_STALL_S:
            time.sleep(2 * watch.tick_s)  # a stall that just ended may not have been ticked yet
        if watch.stalls == self._stalls_seen:
            return
        self._stalls_seen = watch.stalls
        if watch.last_stall_s < RESYNC_AFTER_STALL_S:
            return
        self.node.get_logger().warning(f"this process did not run for {watch.last_stall_s:.0f} s; waiting "
                                       f"for {self.name} to be discovered again before calling it")
        deadline = time.monotonic() + RESYNC_LOSS_WAIT_S
        while client.service_is_ready() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        if not client.wait_for_service(timeout_sec=SERVICE_WAIT_S):
            raise NodeDied(f"{self.name}: service {client.srv_name} not found again in "
                           f"{SERVICE_WAIT_S:.0f} s")
        self._answered_again()
        time.sleep(RESYNC_SETTLE_S)

    def _answered_again(self) -> DescribeEnv.Response:
        """Ask `describe` (which changes nothing) until it is answered; return the answer.

        The first call of a client, and its first after a long stall, can reach the server before
        the server has matched this client's response readers: rmw_fastrtps waits 100 ms for the
        reader, then drops the response. Asked before a call that changes state, as a lost answer
        to `step` cannot be asked for again without stepping twice.
        """
        deadline = time.monotonic() + SERVICE_WAIT_S
        while True:
            future = self._describe.call_async(DescribeEnv.Request())
            try:
                self._waiter.wait(self._describe, future, self.stop, RESYNC_PROBE_S, self.name)
            except NodeDied:
                if time.monotonic() > deadline:
                    raise
                continue
            self._last_call = time.monotonic()
            if future.result() is None:
                raise NodeDied(f"{self.name}: {self._describe.srv_name} failed: {future.exception()}")
            return future.result()

    def _call(self, client, request):
        self._resync(client)
        future = client.call_async(request)
        if not future.done():
            self._waiter.wait(client, future, self.stop, self.call_timeout_s, self.name)
        self._last_call = time.monotonic()
        # An answer is used only while the graph lists one server (8 us a count here): a second one,
        # discovered late or started mid-run, may have been the one that answered.
        resolved = self._resolved.get(client)
        if resolved is None:
            resolved = self._resolved[client] = self.node.resolve_service_name(client.srv_name)
        if self.node.count_services(resolved) > 1:
            require_one_server(self.node, client.srv_name, self.name)
        result = future.result()
        if result is None:
            raise NodeDied(f"{self.name}: {client.srv_name} failed: {future.exception()}")
        return result

    def describe(self) -> DescribeEnv.Response:
        return self._call(self._describe, DescribeEnv.Request())

    def reset(self) -> np.ndarray:
        answer = self._call(self._reset, ResetEnv.Request(seed=-1))
        if not answer.success:
            raise DcurError(f"{self.name}: reset failed: {answer.error}")
        return np.asarray(answer.observation, dtype=np.float64)

    def step(self, action: np.ndarray) -> Transition:
        request = StepEnv.Request()
        request.action = np.asarray(action, dtype=np.float64)
        if self.flow is not None:
            self.flow.before_step()
        answer = self._call(self._step, request)
        if not answer.success:
            raise InvalidAction(f"{self.name}: {answer.error}")
        transition = transition_from_msg(answer.transition)
        if self.flow is not None:
            self.flow.count(transition.done)
        return transition

    def wait_for_transition_subscribers(self, count: int, timeout_s: float = 60.0) -> None:
        """Block until the training transitions publisher has `count` matched subscribers."""
        deadline = time.monotonic() + timeout_s
        while self.describe().transition_subscribers < count:
            if time.monotonic() > deadline:
                raise NodeDied(f"{self.name}: no logger subscribed to its transitions in {timeout_s:.0f} s")
            self.executor.spin_once(timeout_sec=0.05)


class ActingSimulatorClient(SimulatorClient):
    """The training client that hands the simulator whole segments (`sim/act`, see `dcur_ros.acting`).

    A segment goes in requests of at most `MAX_SEGMENT_STEPS` steps (and at most the
    logger's window), each carrying the actor's parameters and the loop's random
    streams; the streams' states in the response become the loop's. One round trip per
    segment replaces one per step, with the same transitions.

    A simulator that offers no `sim/act` (a robot's driver with only reset and step) is
    stepped one by one here instead (`take_steps`, what `sim/act` runs on the other side,
    with the same streams): the same transitions, one round trip per step. `acting` says
    which.
    """

    def __init__(self, node: Node, executor: rclpy.executors.Executor, stop: StopFlag, prefix: str = "",
                 call_timeout_s: float = 30.0, flow: LoggerWindow | None = None) -> None:
        base = f"{prefix.rstrip('/')}/sim" if prefix else "sim"
        self._act = node.create_client(ActEnv, f"{base}/act")
        super().__init__(node, executor, stop, prefix=prefix, call_timeout_s=call_timeout_s, flow=flow)
        # The simulator's services are announced together, and describe has answered by now: a
        # sim/act still unseen after a short grace is not offered.
        self.acting = self._act.wait_for_service(timeout_sec=ACT_GRACE_S)
        if self.acting:
            require_one_server(node, self._act.srv_name, self.name)

    def act_segment(self, segment: Segment, observation: np.ndarray, agent: Any,
                    rng: np.random.Generator) -> SegmentResult:
        if not self.acting:
            return take_steps(self, segment, observation, agent, rng)
        request = ActEnv.Request()
        request.max_episode_length = segment.max_episode_length
        request.start_steps = segment.start_steps
        if segment.uses_policy:
            import torch

            request.policy = policy_description(agent)
            request.actor = array.array("f", actor_parameters(agent).tobytes())  # not element by element
            request.torch_threads = torch.get_num_threads()
        transitions: list[Transition] = []
        lengths: list[int] = []
        rest = segment
        while rest.steps > 0:
            head, _ = rest.split(min(rest.steps, MAX_SEGMENT_STEPS, self._window()), 0)
            chunk, observation = self._act_chunk(request, head, observation, agent, rng)
            transitions.extend(chunk)
            lengths.extend(episode_lengths_after(chunk, head))
            _, rest = rest.split(head.steps, lengths[-1])
        return SegmentResult(transitions, observation, lengths)

    def _window(self) -> int:
        return MAX_SEGMENT_STEPS if self.flow is None else self.flow.window

    def _act_chunk(self, request: ActEnv.Request, segment: Segment, observation: np.ndarray, agent: Any,
                   rng: np.random.Generator) -> tuple[list[Transition], np.ndarray]:
        request.first_step = segment.first_step
        request.steps = segment.steps
        request.episode_length = segment.episode_length
        request.observation = np.asarray(observation, dtype=np.float64)
        request.rng_state = generator_state(rng)
        if segment.uses_policy:
            request.torch_rng_state = array.array("B", torch_stream(agent))
        if self.flow is not None:
            self.flow.before_step(segment.steps)
        answer = self._call(self._act, request)
        if not answer.success:
            raise InvalidAction(f"{self.name}: {answer.error}")
        transitions = list(batch_from_message(answer.transitions).transitions())
        if len(transitions) != segment.steps:
            raise NodeDied(f"{self.name}: asked for {segment.steps} steps, got {len(transitions)}")
        set_generator_state(rng, answer.rng_state)
        if len(answer.torch_rng_state):
            set_torch_stream(agent, bytes(answer.torch_rng_state))
        if self.flow is not None:
            for transition in transitions:
                self.flow.count(transition.done)
        return transitions, np.asarray(answer.observation, dtype=np.float64)


def local_test_env(simulator: SimulatorClient):
    """Build the simulator node's test environment here, from its description (no round trips).

    Same id, seed (+ EVAL_SEED_OFFSET), episode limit and action clipping as the node's
    `sim/eval` environment, so test episodes give the same results as over the
    services, and the same as in-process. Returns a `dcur_ros.sim.Simulator`.
    """
    from dcur_ros.sim import EVAL_SEED_OFFSET, Simulator

    answer = simulator.describe()
    env_id, seed, limit = answer.env_id, int(answer.seed), int(answer.max_episode_steps)
    env = Simulator(env_id, seed + EVAL_SEED_OFFSET, None, bool(answer.clip_actions))
    if env.spec.max_episode_steps != limit:
        env.close()
        env = Simulator(env_id, seed + EVAL_SEED_OFFSET, limit, bool(answer.clip_actions))
    return env


EVALUATORS = ("local", "simulator")


def make_test_env(node: Node, executor: rclpy.executors.Executor, stop: StopFlag, evaluator: str,
                  prefix: str = ""):
    """Return the test environment `evaluator` names: local (a copy built here) or the simulator's sim/eval/*.

    Local test episodes give the same results as the services, with no round trip per step.
    """
    if evaluator not in EVALUATORS:
        raise DcurError(f"parameter evaluator is local or simulator, got {evaluator!r}")
    client = SimulatorClient(node, executor, stop, prefix=prefix, evaluation=True)
    if evaluator == "simulator":
        node.get_logger().info(f"test episodes on the services of {client.name}")
        return client
    node.get_logger().info(f"test episodes on a local copy of the test environment of {client.name}")
    return local_test_env(client)


def services_evaluate_inline(run: Any, test_envs: Any) -> Any:
    """`run` with inline evaluation when any test env is the simulator's services.

    Those calls share this node's executor with training, so they cannot run on a thread;
    asking for concurrent evaluation then is an error.
    """
    if not any(isinstance(env, SimulatorClient) for env in test_envs):
        return run
    if run.evaluation == "concurrent":
        raise DcurError("evaluation concurrent needs evaluator local (the simulator's services are "
                        "called from the training thread)")
    return run.replace(evaluation="inline")
