"""What every dcur-ros node shares: start-up, shutdown on signals, QoS, conversions."""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable

import numpy as np
import rclpy
from dcur_interfaces.msg import EpisodeResult as EpisodeResultMsg
from dcur_interfaces.msg import EvaluationResult as EvaluationResultMsg
from dcur_interfaces.msg import Transition as TransitionMsg
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from dcur_ros.launch.environment import apply_localhost_defaults
from dcur_ros.transitions import EpisodeResult, EvaluationResult, Transition

DEFAULT_PREFIX = "/dcur"

LOSSLESS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_ALL,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
    depth=1,
)
"""Reliable delivery that keeps everything: no transition may be dropped."""

LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""The latest value, delivered to late subscribers too (status topics)."""


class StopFlag:
    """Set by SIGINT or SIGTERM, so a node's loop can finish and close cleanly."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.signal_name = ""

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum: int, _frame: object) -> None:
        self.signal_name = signal.Signals(signum).name
        self._event.set()

    def set(self) -> None:
        self._event.set()

    def __bool__(self) -> bool:
        return self._event.is_set()


def init_ros(args: list[str] | None = None) -> StopFlag:
    """rclpy.init with our own signal handling and the localhost DDS defaults."""
    apply_localhost_defaults()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopFlag()
    stop.install()
    return stop


def shutdown_ros(node: Node | None) -> None:
    if node is not None:
        node.destroy_node()
    if rclpy.ok():
        rclpy.try_shutdown()


def spin_until(node: Node, condition: Callable[[], bool], stop: StopFlag, timeout_s: float | None,
               what: str, executor: rclpy.executors.Executor | None = None) -> None:
    """Spin `node` until `condition()` holds; raise TimeoutError naming `what`."""
    import time

    from dcur_ros.errors import NodeDied

    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    spin = executor.spin_once if executor is not None else (lambda timeout_sec: rclpy.spin_once(
        node, timeout_sec=timeout_sec))
    while not condition():
        if stop:
            raise KeyboardInterrupt
        if deadline is not None and time.monotonic() > deadline:
            raise NodeDied(f"timed out after {timeout_s:.0f} s waiting for {what}")
        spin(timeout_sec=0.05)


def fill_transition_msg(msg: TransitionMsg, t: Transition) -> TransitionMsg:
    """Set `msg` (a new message, or a response's own field) from `t`."""
    msg.index = t.index
    msg.episode = t.episode
    msg.step = t.step
    msg.observation = np.asarray(t.observation, dtype=np.float64)
    msg.action = np.asarray(t.action, dtype=np.float64)
    msg.reward = float(t.reward)
    msg.next_observation = np.asarray(t.next_observation, dtype=np.float64)
    msg.terminated = bool(t.terminated)
    msg.truncated = bool(t.truncated)
    return msg


def transition_to_msg(t: Transition) -> TransitionMsg:
    return fill_transition_msg(TransitionMsg(), t)


def transition_from_msg(msg: TransitionMsg) -> Transition:
    return Transition(
        index=int(msg.index),
        episode=int(msg.episode),
        step=int(msg.step),
        observation=np.asarray(msg.observation, dtype=np.float64),
        action=np.asarray(msg.action, dtype=np.float64),
        reward=float(msg.reward),
        next_observation=np.asarray(msg.next_observation, dtype=np.float64),
        terminated=bool(msg.terminated),
        truncated=bool(msg.truncated),
    )


def episode_to_msg(e: EpisodeResult) -> EpisodeResultMsg:
    return EpisodeResultMsg(
        episode=e.episode,
        episode_return=float(e.episode_return),
        length=e.length,
        first_index=e.first_index,
        end_index=e.end_index,
        terminated=e.terminated,
        truncated=e.truncated,
        wall_time=float(e.wall_time),
    )


def evaluation_to_msg(e: EvaluationResult) -> EvaluationResultMsg:
    msg = EvaluationResultMsg()
    msg.epoch = e.epoch
    msg.env_steps = e.env_steps
    msg.gradient_steps = e.gradient_steps
    msg.episode_returns = [float(x) for x in e.episode_returns]
    msg.episode_lengths = [int(x) for x in e.episode_lengths]
    msg.mean_return = e.mean_return
    msg.std_return = e.std_return
    msg.min_return = e.min_return
    msg.max_return = e.max_return
    msg.mean_length = e.mean_length
    msg.wall_time = float(e.wall_time)
    return msg
