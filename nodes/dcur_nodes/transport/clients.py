"""Service clients of the simulator node, seen through the `EnvPort` interface.

The loops of `dcur_ros` drive a simulator node through these exactly as they drive an
in-process `Simulator`. Every call is `dcur_nodes.transport.exchange.call`: sent again,
unchanged, while no reply comes. Each request that changes the environment carries a
sequence number, so the simulator answers a copy it has seen from its cache and never steps
twice; a lost reply (a stalled process, a lease expiry, a response dropped before its reader
matched) costs one more try and nothing else. A simulator's replies carry no token (a robot's
driver knows none), so a client counts the service's servers instead: two of them stop it.
"""

from __future__ import annotations

import array
from typing import Any

import numpy as np
import rclpy
from dcur_interfaces.srv import ActEnv, DescribeEnv, ResetEnv, StepEnv
from rclpy.node import Node

from dcur_nodes.common import StopFlag, transition_from_msg
from dcur_nodes.transport.exchange import SERVICE_WAIT_S, call, producer_name, require_one_server, run_token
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

ACT_GRACE_S = 3.0
"""How long sim/act may lag the other services of a simulator that offers it."""


class SimulatorClient:
    """`EnvPort` over a simulator node's services (training or test environment)."""

    def __init__(self, node: Node, executor: rclpy.executors.Executor, stop: StopFlag,
                 prefix: str = "", evaluation: bool = False, call_timeout_s: float = 300.0) -> None:
        """Clients of `sim/...` in `node`'s namespace, or of `PREFIX/sim/...` when `prefix` is given."""
        self.node = node
        self.executor = executor
        self.stop = stop
        self.call_timeout_s = call_timeout_s
        self.token = run_token(node)
        self.producer = producer_name(node)
        self.sequence = 0
        base = f"{prefix.rstrip('/')}/sim" if prefix else "sim"
        env_base = f"{base}/eval" if evaluation else base
        self.name = f"simulator ({env_base})"
        self._describe = node.create_client(DescribeEnv, f"{base}/describe")
        self._reset = node.create_client(ResetEnv, f"{env_base}/reset")
        self._step = node.create_client(StepEnv, f"{env_base}/step")
        for client in (self._describe, self._reset, self._step):
            if not client.wait_for_service(timeout_sec=SERVICE_WAIT_S):
                raise NodeDied(f"{self.name}: service {client.srv_name} not found in {SERVICE_WAIT_S:.0f} s")
        for client in (self._describe, self._reset, self._step):
            require_one_server(node, client.srv_name, self.name)
        self.spec = env_spec_from_message(self.describe())

    def _call(self, client, request):
        if hasattr(request, "sequence"):
            self.sequence += 1
            request.token, request.producer, request.sequence = self.token, self.producer, self.sequence
        result = call(self.node, client, request, self.executor, self.stop, self.call_timeout_s, self.name)
        # An answer is used only while the graph lists one server (8 us a count here): a second one,
        # discovered late or started mid-run, may have been the one that answered.
        if self.node.count_services(client.service_name) > 1:
            require_one_server(self.node, client.srv_name, self.name)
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
        answer = self._call(self._step, request)
        if not answer.success:
            raise InvalidAction(f"{self.name}: {answer.error}")
        return transition_from_msg(answer.transition)


class ActingSimulatorClient(SimulatorClient):
    """The training client that hands the simulator whole segments (`sim/act`, see `dcur_ros.acting`).

    A segment goes in requests of at most `MAX_SEGMENT_STEPS` steps, each carrying the
    actor's parameters and the loop's random streams; the streams' states in the response
    become the loop's. One round trip per segment replaces one per step, with the same
    transitions.

    A simulator that offers no `sim/act` (a robot's driver with only reset and step) is
    stepped one by one here instead (`take_steps`, what `sim/act` runs on the other side,
    with the same streams): the same transitions, one round trip per step. `acting` says
    which.
    """

    def __init__(self, node: Node, executor: rclpy.executors.Executor, stop: StopFlag, prefix: str = "",
                 call_timeout_s: float = 300.0) -> None:
        base = f"{prefix.rstrip('/')}/sim" if prefix else "sim"
        self._act = node.create_client(ActEnv, f"{base}/act")
        super().__init__(node, executor, stop, prefix=prefix, call_timeout_s=call_timeout_s)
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
            head, _ = rest.split(min(rest.steps, MAX_SEGMENT_STEPS), 0)
            chunk, observation = self._act_chunk(request, head, observation, agent, rng)
            transitions.extend(chunk)
            lengths.extend(episode_lengths_after(chunk, head))
            _, rest = rest.split(head.steps, lengths[-1])
        return SegmentResult(transitions, observation, lengths)

    def _act_chunk(self, request: ActEnv.Request, segment: Segment, observation: np.ndarray, agent: Any,
                   rng: np.random.Generator) -> tuple[list[Transition], np.ndarray]:
        request.first_step = segment.first_step
        request.steps = segment.steps
        request.episode_length = segment.episode_length
        request.observation = np.asarray(observation, dtype=np.float64)
        request.rng_state = generator_state(rng)
        if segment.uses_policy:
            request.torch_rng_state = array.array("B", torch_stream(agent))
        answer = self._call(self._act, request)
        if not answer.success:
            raise InvalidAction(f"{self.name}: {answer.error}")
        transitions = list(batch_from_message(answer.transitions).transitions())
        if len(transitions) != segment.steps:
            raise NodeDied(f"{self.name}: asked for {segment.steps} steps, got {len(transitions)}")
        set_generator_state(rng, answer.rng_state)
        if len(answer.torch_rng_state):
            set_torch_stream(agent, bytes(answer.torch_rng_state))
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
    """Return the test environment `test_env` names: local (a copy built here) or the simulator's sim/eval/*.

    Local test episodes give the same results as the services, with no round trip per step.
    """
    if evaluator not in EVALUATORS:
        raise DcurError(f"parameter test_env is local or simulator, got {evaluator!r}")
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
        raise DcurError("evaluation concurrent needs test_env local (the simulator's services are "
                        "called from the training thread)")
    return run.replace(evaluation="inline")
