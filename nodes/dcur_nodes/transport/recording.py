"""`LoggerClient`: the teacher's side of `logger/record`, what the run makes handed to the logger.

The teacher holds every transition once its simulator has answered, so it is the one that
pushes them: in requests of `batch` transitions (with the episodes they finished and the
evaluations since the last request), one request in flight while the next batch is made.
The logger's reply is the acknowledgement (what is on disk); a request without one is sent
again, unchanged, and the logger skips what it already has. So flow control falls out: the
teacher is never more than two batches ahead of the bag, and a stalled logger stalls the
teacher, which loses nothing.
"""

from __future__ import annotations

from typing import Any

import rclpy
from dcur_interfaces.msg import EpisodeResult as EpisodeResultMsg
from dcur_interfaces.msg import EvaluationResult as EvaluationResultMsg
from dcur_interfaces.srv import Record
from rclpy.node import Node

from dcur_nodes.common import StopFlag
from dcur_nodes.transport.exchange import SERVICE_WAIT_S, call, intruder_policy, producer_name, run_token
from dcur_ros.errors import DcurError, NodeDied
from dcur_ros.messages import fill_batch, fill_episode, fill_evaluation
from dcur_ros.transitions import EpisodeResult, EvaluationResult, Transition, TransitionArrays


class LoggerClient:
    """A `TransitionSink` that records through the run's logger (`logger/record`).

    `flush()` returns once everything written so far is on disk (before a checkpoint, at the
    end). A reply that is not a success (a gap, a bad transition) raises DcurError with the
    logger's reason; no reply for `timeout_s` (0: wait for ever) raises NodeDied.
    """

    def __init__(self, node: Node, executor: rclpy.executors.Executor, stop: StopFlag, batch: int = 1024,
                 timeout_s: float = 300.0) -> None:
        self.node = node
        self.executor = executor
        self.stop = stop
        self.batch = max(1, int(batch))
        self.timeout_s = float(timeout_s)
        self.token, self.policy = run_token(node), intruder_policy(node)
        self.producer = producer_name(node)
        self.client = node.create_client(Record, "logger/record")
        if not self.client.wait_for_service(timeout_sec=SERVICE_WAIT_S):
            raise NodeDied(f"no logger serves {self.client.srv_name} after {SERVICE_WAIT_S:.0f} s")
        self.transitions: list[Transition] = []
        self.episodes: list[EpisodeResult] = []
        self.evaluations: list[EvaluationResult] = []
        self.in_flight: tuple[Record.Request, Any] | None = None
        self.recorded = self._answer(self._request(), None)
        """The logger's latest reply: what it has on disk (transitions, episodes, evaluations)."""

    # ------------------------------------------------------------------ TransitionSink

    def write_transition(self, transition: Transition) -> None:
        self.transitions.append(transition)
        if len(self.transitions) >= self.batch:
            self.send()

    def write_episode(self, episode: EpisodeResult) -> None:
        self.episodes.append(episode)

    def write_evaluation(self, evaluation: EvaluationResult) -> None:
        self.evaluations.append(evaluation)
        self.send()

    # ------------------------------------------------------------------ the exchange

    def send(self) -> None:
        """Wait for the request in flight to be answered, then send what is pending (without waiting)."""
        self._wait()
        if not (self.transitions or self.episodes or self.evaluations):
            return
        request = self._request()
        self.transitions, self.episodes, self.evaluations = [], [], []
        self.in_flight = (request, self.client.call_async(request))

    def flush(self) -> Record.Response:
        """Send what is pending and return the logger's reply once all of it is on disk."""
        self.send()
        self._wait()
        return self.recorded

    def _wait(self) -> None:
        if self.in_flight is not None:
            request, future = self.in_flight
            self.recorded = self._answer(request, future)
            self.in_flight = None

    def _answer(self, request: Record.Request, sent: Any) -> Record.Response:
        reply = call(self.node, self.client, request, self.executor, self.stop, self.timeout_s, "logger",
                     token=self.token, policy=self.policy, sent=sent)
        if not reply.success:
            raise DcurError(f"the logger refused {self.client.srv_name}: {reply.error}")
        return reply

    def _request(self) -> Record.Request:
        request = Record.Request(token=self.token, producer=self.producer)
        if self.transitions:
            fill_batch(request.transitions, TransitionArrays.from_transitions(self.transitions))
        if self.episodes:
            request.first_episode = self.episodes[0].episode
            request.episodes = [fill_episode(EpisodeResultMsg(), e) for e in self.episodes]
        if self.evaluations:
            request.first_evaluation = self.evaluations[0].epoch
            request.evaluations = [fill_evaluation(EvaluationResultMsg(), e) for e in self.evaluations]
        return request
