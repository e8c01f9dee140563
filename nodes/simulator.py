"""The simulator node: a gymnasium environment answering reset and step requests.

Training steps (`{prefix}/sim/step`) are published on `{prefix}/transitions`, with a
gap-free index, and finished episodes on `{prefix}/episodes`. A second environment,
seeded apart, answers `{prefix}/sim/eval/...` for test episodes; it is never
published, so evaluation cannot disturb the training episodes or their index.
"""

from __future__ import annotations

import argparse
import sys

import rclpy
from rclpy.node import Node

from dcur_interfaces.msg import EpisodeResult as EpisodeResultMsg
from dcur_interfaces.msg import Transition as TransitionMsg
from dcur_interfaces.srv import DescribeEnv, ResetEnv, StepEnv
from dcur_ros.errors import DcurError, InvalidAction
from dcur_ros.sim import EVAL_SEED_OFFSET, Simulator
from nodes.common import (
    DEFAULT_PREFIX,
    LOSSLESS_QOS,
    episode_to_msg,
    init_ros,
    shutdown_ros,
    transition_to_msg,
)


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
        msg = transition_to_msg(transition)
        response.success = True
        response.transition = msg
        if publish:
            self.transitions_pub.publish(msg)
            episode = env.finished_episode(transition)
            if episode is not None:
                self.episodes_pub.publish(episode_to_msg(episode))
        return response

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
        while not stop:
            executor.spin_once(timeout_sec=0.1)
        return 0
    finally:
        shutdown_ros(node)


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    known, rest = parser.parse_known_args()
    sys.exit(main(known, rest))
