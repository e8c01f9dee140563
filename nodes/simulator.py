"""The simulator node: a gymnasium environment answering reset and step requests.

Training steps (`{prefix}/sim/step`) are published on `{prefix}/transitions`, with a
gap-free index, and finished episodes on `{prefix}/episodes`. A second environment,
seeded apart, answers `{prefix}/sim/eval/...` for test episodes; it is never
published, so evaluation cannot disturb the training episodes or their index.

The node serves its services from a wait set that holds only them (`serve`), built
once, instead of `executor.spin_once`, which rebuilds a wait set over every entity
and a timeout timer for each request; the executor still runs whatever else the node
has (QoS event handlers) whenever the services are idle and every few hundred requests.
"""

from __future__ import annotations

import argparse
import sys

import rclpy
from dcur_interfaces.msg import EpisodeResult as EpisodeResultMsg
from dcur_interfaces.msg import Transition as TransitionMsg
from dcur_interfaces.srv import DescribeEnv, ResetEnv, StepEnv
from dcur_nodes.common import (
    DEFAULT_PREFIX,
    LOSSLESS_QOS,
    StopFlag,
    episode_to_msg,
    fill_transition_msg,
    init_ros,
    shutdown_ros,
)
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from dcur_ros.errors import DcurError, InvalidAction
from dcur_ros.sim import EVAL_SEED_OFFSET, Simulator

IDLE_WAIT_NS = 100_000_000
"""How long `serve` waits for a request before it checks the stop flag and spins the executor."""
SPIN_EVERY = 500
"""`serve` also lets the executor run once every this many requests."""


class SimulatorNode(Node):
    def __init__(self, defaults: argparse.Namespace) -> None:
        super().__init__("simulator")
        self.declare_parameter("env_id", defaults.env)
        self.declare_parameter("seed", defaults.seed)
        self.declare_parameter("max_episode_steps", defaults.max_episode_steps)
        self.declare_parameter("clip_actions", defaults.clip_actions)
        self.declare_parameter("prefix", defaults.prefix)
        env_id = self.get_parameter("env_id").value
        seed = int(self.get_parameter("seed").value)
        max_steps = int(self.get_parameter("max_episode_steps").value) or None
        clip = bool(self.get_parameter("clip_actions").value)
        prefix = str(self.get_parameter("prefix").value).rstrip("/")

        self.train_env = Simulator(env_id, seed, max_steps, clip)
        self.eval_env = Simulator(env_id, seed + EVAL_SEED_OFFSET, max_steps, clip)
        self.seed = seed
        self.defer_publishing = False
        """When True, training steps queue their messages in `outbox`, to be published once the
        response is on its way (`serve` does this, which takes publishing off the round trip)."""
        self.outbox: list = []
        self.transitions_pub = self.create_publisher(TransitionMsg, f"{prefix}/transitions", LOSSLESS_QOS)
        self.episodes_pub = self.create_publisher(EpisodeResultMsg, f"{prefix}/episodes", LOSSLESS_QOS)
        self.create_service(ResetEnv, f"{prefix}/sim/reset", self._reset_train)
        self.create_service(StepEnv, f"{prefix}/sim/step", self._step_train)
        self.create_service(ResetEnv, f"{prefix}/sim/eval/reset", self._reset_eval)
        self.create_service(StepEnv, f"{prefix}/sim/eval/step", self._step_eval)
        self.create_service(DescribeEnv, f"{prefix}/sim/describe", self._describe)
        spec = self.train_env.spec
        self.get_logger().info(
            f"{env_id} (obs {spec.observation_dim}, act {spec.action_dim}), seed {seed}, "
            f"services under {prefix}/sim"
        )

    def _reset(self, env: Simulator, request: ResetEnv.Request, response: ResetEnv.Response):
        try:
            obs = env.reset(seed=None if request.seed < 0 else int(request.seed))
        except DcurError as exc:
            response.success, response.error = False, str(exc)
            return response
        response.success = True
        response.observation = obs
        response.episode = env.episode
        return response

    def _step(self, env: Simulator, request: StepEnv.Request, response: StepEnv.Response,
              publish: bool):
        try:
            transition = env.step(request.action)
        except InvalidAction as exc:
            response.success, response.error = False, str(exc)
            return response
        msg = fill_transition_msg(response.transition, transition)
        response.success = True
        if publish:
            outgoing = [(self.transitions_pub, msg)]
            episode = env.finished_episode(transition)
            if episode is not None:
                outgoing.append((self.episodes_pub, episode_to_msg(episode)))
            if self.defer_publishing:
                self.outbox.extend(outgoing)
            else:
                for publisher, message in outgoing:
                    publisher.publish(message)
        return response

    def publish_outbox(self) -> None:
        """Publish what `_step` deferred, in order (`serve` calls it after sending each response)."""
        outbox, self.outbox = self.outbox, []
        for publisher, message in outbox:
            publisher.publish(message)

    def _reset_train(self, request, response):
        return self._reset(self.train_env, request, response)

    def _reset_eval(self, request, response):
        return self._reset(self.eval_env, request, response)

    def _step_train(self, request, response):
        return self._step(self.train_env, request, response, publish=True)

    def _step_eval(self, request, response):
        return self._step(self.eval_env, request, response, publish=False)

    def _describe(self, _request, response: DescribeEnv.Response):
        spec = self.train_env.spec
        response.env_id = spec.env_id
        response.observation_dim = spec.observation_dim
        response.action_dim = spec.action_dim
        response.action_low = list(spec.action_low)
        response.action_high = list(spec.action_high)
        response.max_episode_steps = spec.max_episode_steps
        response.seed = self.seed
        response.clip_actions = self.train_env.clip_actions
        response.transition_subscribers = self.transitions_pub.get_subscription_count()
        return response


def serve(node: SimulatorNode, executor: rclpy.executors.Executor, stop: StopFlag) -> None:
    """Answer `node`'s service requests, as the executor would, until `stop` is set.

    Each response is sent before the transition (and episode) it carries is published,
    so the caller can go on while the simulator publishes; the order on every topic is
    unchanged.
    """
    node.defer_publishing = True
    context_handle = node.context.handle
    services: tuple = ()
    wait_set = None
    served = 0
    while not stop:
        current = tuple(node.services)
        if wait_set is None or current != services:
            services = current
            wait_set = _rclpy.WaitSet(0, 0, 0, 0, len(services), 0, context_handle)
        taken = []
        with context_handle:
            wait_set.clear_entities()
            for service in services:
                wait_set.add_service(service.handle)
            wait_set.wait(IDLE_WAIT_NS)
            for i, service in enumerate(services):
                if wait_set.is_ready("service", i):
                    with service.handle:
                        request, header = service.handle.service_take_request(service.srv_type.Request)
                    if header is not None:
                        taken.append((service, request, header))
        for service, request, header in taken:
            service.send_response(service.callback(request, service.srv_type.Response()), header)
            node.publish_outbox()
        served += len(taken)
        if not taken or served >= SPIN_EVERY:
            served = 0
            executor.spin_once(timeout_sec=0)
            node.publish_outbox()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", default="Hopper-v5", help="gymnasium environment id")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-episode-steps", type=int, default=0, help="0: the environment's own limit")
    parser.add_argument("--clip-actions", action="store_true", help="clip out-of-bounds actions")
    parser.add_argument("--prefix", default=DEFAULT_PREFIX, help="topic and service prefix")


def main(args: argparse.Namespace, ros_args: list[str]) -> int:
    stop = init_ros(ros_args)
    node = None
    try:
        node = SimulatorNode(args)
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        serve(node, executor, stop)
        return 0
    finally:
        shutdown_ros(node)


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    known, rest = parser.parse_known_args()
    sys.exit(main(known, rest))
