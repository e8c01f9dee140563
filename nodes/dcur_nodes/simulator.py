"""The simulator node: a gymnasium environment answering reset, step and act requests.

Training steps (`sim/step`, or a segment of them with `sim/act`) are answered to the caller,
which records them, and published for anyone watching on `transitions` (finished episodes on
`episodes`), after the reply is on its way. A second environment, seeded apart, answers
`sim/eval/{reset,step}` and is never published. `sim/describe` tells the spaces. A request
without the run's token is refused (`dcur_nodes.transport.exchange.TokenCheck`), and a
numbered request seen before is answered from the cache of its producer's last reply, so a
step whose reply was lost is never taken twice. All names are relative to the node's
namespace (`--ros-args -r __ns:=/lab/run3`). Parameters: see `dcur node simulator --help`.
"""

from __future__ import annotations

import array
import dataclasses
import sys

import numpy as np
import rclpy
from dcur_interfaces.msg import EpisodeResult as EpisodeResultMsg
from dcur_interfaces.msg import Transition as TransitionMsg
from dcur_interfaces.srv import ActEnv, DescribeEnv, ResetEnv, StepEnv
from rclpy.node import Node

from dcur_nodes.common import (
    OBSERVER_QOS,
    StopFlag,
    declare_parameters,
    episode_to_msg,
    refuse_undeclared,
    run_node,
    shutdown_ros,
)
from dcur_nodes.transport.exchange import ReplyCache, TokenCheck
from dcur_ros.acting import Segment, SegmentServer
from dcur_ros.errors import DcurError, InvalidAction
from dcur_ros.launch.nodes import SIMULATOR
from dcur_ros.messages import fill_batch, fill_env_spec, fill_transition
from dcur_ros.robot import load_robot_spec
from dcur_ros.sim import EVAL_SEED_OFFSET, Simulator
from dcur_ros.transitions import EpisodeResult, Transition, TransitionArrays


def robot_simulators(spec_path: str, seed: int, max_steps: int | None,
                     clip: bool) -> tuple[Simulator, Simulator]:
    """Build the training and test Simulators of a robot spec (the test one on its test_namespace)."""
    from gymnasium.wrappers import TimeLimit

    from dcur_nodes.robot_env import RobotEnv

    robot = load_robot_spec(spec_path)
    limit = min(max_steps or robot.max_episode_steps, robot.max_episode_steps)
    spec = dataclasses.replace(robot.env_spec(), max_episode_steps=limit)
    train = Simulator.over(TimeLimit(RobotEnv(robot), limit), spec, seed, clip)
    test = Simulator.over(TimeLimit(RobotEnv(robot.for_tests(), node_name="robot_test"), limit), spec,
                          seed + EVAL_SEED_OFFSET, clip)
    return train, test


class SimulatorNode(Node):
    def __init__(self) -> None:
        super().__init__("simulator")
        values = declare_parameters(self, SIMULATOR.parameters)
        refuse_undeclared(self)
        env_id = str(values["env_id"])
        seed = int(values["seed"])
        max_steps = int(values["max_episode_steps"]) or None
        clip = bool(values["clip_actions"])

        if values["robot"]:
            self.train_env, self.eval_env = robot_simulators(str(values["robot"]), seed, max_steps, clip)
        else:
            self.train_env = Simulator(env_id, seed, max_steps, clip)
            self.eval_env = Simulator(env_id, seed + EVAL_SEED_OFFSET, max_steps, clip)
        restore = str(values["restore"])
        if restore:
            self._restore(restore)
        self.seed = seed
        self.defer_publishing = False
        """When True, training steps queue their messages in `outbox`, to be published once the
        response is on its way (`serve` does this, which takes publishing off the round trip)."""
        self.outbox: list = []
        self.transitions_pub = self.create_publisher(TransitionMsg, "transitions", OBSERVER_QOS)
        self.episodes_pub = self.create_publisher(EpisodeResultMsg, "episodes", OBSERVER_QOS)
        self.tokens = TokenCheck(self)
        self.replies = ReplyCache()
        self._serve(ResetEnv, "sim/reset", self._reset_train)
        self._serve(StepEnv, "sim/step", self._step_train)
        self._serve(ActEnv, "sim/act", self._act_train)
        self.segments = SegmentServer()
        if bool(values["prepare_acting"]):
            self.segments.prepare(self.train_env.spec)
        self._serve(ResetEnv, "sim/eval/reset", self._reset_eval)
        self._serve(StepEnv, "sim/eval/step", self._step_eval)
        self.create_service(DescribeEnv, "sim/describe", self._describe)
        spec = self.train_env.spec
        self.get_logger().info(
            f"{env_id} (obs {spec.observation_dim}, act {spec.action_dim}), seed {seed}, "
            f"services under {self.get_namespace().rstrip('/')}/sim"
        )

    def _serve(self, srv_type, name: str, handler) -> None:
        """Serve `name`: refuse a request without the run's token, answer a numbered one seen before again."""
        def answer(request, response):
            if not self.tokens.admits(request, name):
                response.success, response.error = False, "refused: the request has not the run's token"
                return response
            return self.replies.answer(name, request, response, handler)

        self.create_service(srv_type, name, answer)

    def _restore(self, path: str) -> None:
        """Replay both environments to a checkpoint's states (see `dcur_ros.envstate`)."""
        from dcur_ros.envstate import restore_simulator
        from dcur_ros.results.resume import read_restore_file

        train, evaluation = read_restore_file(path)
        if train is not None:
            restore_simulator(self.train_env, train, "training environment")
        restore_simulator(self.eval_env, evaluation, "test environment")
        self.get_logger().info(f"restored from {path}: training env at index {self.train_env.next_index}, "
                               f"episode {self.train_env.episode}; test env after {evaluation.resets} resets")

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
        msg = fill_transition(response.transition, transition)
        response.success = True
        if publish:
            self._publish_step(transition, msg)
        return response

    def _publish_step(self, transition: Transition, msg: TransitionMsg | None = None) -> None:
        """Publish a training step (and the episode it finished), or queue it in `outbox`.

        Queued steps become messages when they are published (`msg`, when given, is the
        response's own), which keeps that work off a `sim/act` round trip.
        """
        outgoing = [(self.transitions_pub, transition if msg is None else msg)]
        episode = self.train_env.finished_episode(transition)
        if episode is not None:
            outgoing.append((self.episodes_pub, episode))
        if self.defer_publishing:
            self.outbox.extend(outgoing)
        else:
            for publisher, payload in outgoing:
                publisher.publish(as_message(payload))

    def _act_train(self, request: ActEnv.Request, response: ActEnv.Response):
        """Act a segment of training steps (`dcur_ros.acting`), each published as `sim/step` publishes it."""
        segment = Segment(first_step=request.first_step, steps=request.steps,
                          start_steps=request.start_steps, episode_length=request.episode_length,
                          max_episode_length=request.max_episode_length)
        env = PublishingTrainEnv(self)
        try:
            result, rng_state, torch_rng_state = self.segments.take(
                env, segment, np.asarray(request.observation, dtype=np.float64), request.policy,
                np.asarray(request.actor, dtype=np.float32), int(request.torch_threads), request.rng_state,
                bytes(request.torch_rng_state))
        except DcurError as exc:  # InvalidAction included: the steps before it stay taken and published
            response.success, response.error = False, str(exc)
            if env.transitions:
                fill_batch(response.transitions, TransitionArrays.from_transitions(env.transitions))
            return response
        response.success = True
        if result.transitions:
            fill_batch(response.transitions, TransitionArrays.from_transitions(result.transitions))
        response.observation = result.observation
        response.rng_state = rng_state
        response.torch_rng_state = array.array("B", torch_rng_state)
        return response

    def publish_outbox(self) -> None:
        """Publish what `_step` deferred, in order (`serve` calls it after sending each response)."""
        outbox, self.outbox = self.outbox, []
        for publisher, payload in outbox:
            publisher.publish(as_message(payload))

    def _reset_train(self, request, response):
        return self._reset(self.train_env, request, response)

    def _reset_eval(self, request, response):
        return self._reset(self.eval_env, request, response)

    def _step_train(self, request, response):
        return self._step(self.train_env, request, response, publish=True)

    def _step_eval(self, request, response):
        return self._step(self.eval_env, request, response, publish=False)

    def _describe(self, _request, response: DescribeEnv.Response):
        fill_env_spec(response, self.train_env.spec)
        response.seed = self.seed
        response.clip_actions = self.train_env.clip_actions
        response.transition_subscribers = self.transitions_pub.get_subscription_count()
        return response


class PublishingTrainEnv:
    """The training environment as a `sim/act` segment steps it: each step published as `sim/step`'s."""

    def __init__(self, node: SimulatorNode) -> None:
        self.node = node
        self.spec = node.train_env.spec
        self.transitions: list[Transition] = []

    def reset(self):
        return self.node.train_env.reset()

    def step(self, action):
        transition = self.node.train_env.step(action)
        self.node._publish_step(transition)
        self.transitions.append(transition)
        return transition


def as_message(payload):
    """Return the message to publish for an outbox entry: a Transition or EpisodeResult converted, else it."""
    if isinstance(payload, Transition):
        return fill_transition(TransitionMsg(), payload)
    if isinstance(payload, EpisodeResult):
        return episode_to_msg(payload)
    return payload


def serve(node: SimulatorNode, executor: rclpy.executors.Executor, stop: StopFlag) -> None:
    """Answer `node`'s requests until `stop` is set, each response sent before what it publishes.

    A request without the run's token stops it in fail mode (`TokenCheck`), with one line.
    """
    node.defer_publishing = True
    while not stop:
        executor.spin_once(timeout_sec=0.1)
        node.publish_outbox()
        node.tokens.raise_error()


def main(args: list[str] | None = None) -> int:
    """`python -m dcur_nodes.simulator --ros-args ...` (or `ros2 run dcur_nodes simulator`)."""
    def body(stop: StopFlag) -> None:
        node = None
        try:
            node = SimulatorNode()
            executor = rclpy.executors.SingleThreadedExecutor()
            executor.add_node(node)
            stop.defer()
            serve(node, executor, stop)
        finally:
            shutdown_ros(node)

    return run_node("simulator", body, args)


if __name__ == "__main__":
    sys.exit(main())
