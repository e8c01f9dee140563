"""The logger node: records the run's transitions, episodes and evaluations to an MCAP bag.

Its producer (the teacher) hands it what it made in `logger/record` requests (push: the
teacher holds every transition once its simulator has answered, and a robot's driver then
needs to publish nothing). The reply says what is on disk: it is the acknowledgement. The
logger is idempotent: a request sent again (its reply was lost) is answered from its counts,
and items it already has are skipped, never written twice; a request that would leave a gap
is refused. A request without the run's token is an intruder's (docs/reliability.md). After
each request the bag is flushed and the count of transitions is published, latched, on
`logger/recorded` for anyone watching. Transitions are written under the canonical names
/dcur/transitions, /dcur/episodes and /dcur/evaluations whatever the run's namespace.
SIGINT or SIGTERM closes the bag cleanly; with `append` it continues a closed bag in a new
storage file (a resumed run).

It also keeps what it has recorded in memory and serves it on `logger/fetch` to the live
players of students that follow the run (docs/live.md), with the `total` the producer will
record: a read that needs no token. Parameters: see `dcur node logger --help`.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from dcur_interfaces.srv import DescribeEnv, FetchRecorded, Record
from rclpy.node import Node
from std_msgs.msg import UInt64

from dcur_nodes.common import (
    LATCHED_QOS,
    StopFlag,
    declare_parameters,
    refuse_undeclared,
    require,
    run_node,
    shutdown_ros,
)
from dcur_nodes.transport.exchange import TokenCheck, require_one_server
from dcur_ros import __version__
from dcur_ros.bag.schema import EPISODES_TOPIC, EVALUATIONS_TOPIC, TRANSITIONS_TOPIC
from dcur_ros.bag.writer import BagWriter
from dcur_ros.errors import DcurError
from dcur_ros.launch.nodes import LOGGER
from dcur_ros.messages import (
    batch_from_message,
    env_spec_from_message,
    episode_from_message,
    evaluation_from_message,
    fill_batch,
)
from dcur_ros.messages.checks import TransitionCheck
from dcur_ros.provenance import spec_provenance
from dcur_ros.transitions import RecordedTransitions

EXIT_CONTINUITY = 3


class LoggerNode(Node):
    def __init__(self) -> None:
        super().__init__("logger")
        values = declare_parameters(self, LOGGER.parameters)
        refuse_undeclared(self)
        self.out = Path(require(values, "out", "logger"))
        try:
            self.provenance = json.loads(values["provenance"] or "{}")
        except json.JSONDecodeError as exc:
            raise DcurError(f"parameter provenance is not valid JSON: {exc}") from None
        if not isinstance(self.provenance, dict):
            raise DcurError("parameter provenance must be a JSON object")
        self.overwrite = bool(values["overwrite"])
        self.append = bool(values["append"])
        self.compression = str(values["compression"])
        self.max_bag_size = int(values["max_bag_size"])
        self.describe_timeout = float(values["describe_timeout"])
        self.total = int(values["total"])
        self.recording: RecordedTransitions | None = None
        """Every transition on disk, for `logger/fetch`."""
        self.writer: BagWriter | None = None
        self.error: str | None = None
        self.tokens = TokenCheck(self)
        self.requests = self.repeated = 0
        self.recorded_pub = self.create_publisher(UInt64, "logger/recorded", LATCHED_QOS)

    @property
    def recorded(self) -> int:
        return 0 if self.writer is None else self.writer.counts[TRANSITIONS_TOPIC]

    def open_bag(self) -> None:
        """Ask the simulator for its spaces (if it answers), open (or continue) the bag, then serve."""
        provenance = {"dcur.version": __version__, "dcur.producer": "ros", **self.provenance}
        client = self.create_client(DescribeEnv, "sim/describe")
        if self.describe_timeout > 0 and client.wait_for_service(timeout_sec=self.describe_timeout):
            require_one_server(self, client.srv_name, "logger")  # whose spaces would the bag record?
            future = client.call_async(DescribeEnv.Request())
            deadline = time.monotonic() + self.describe_timeout
            while not future.done() and time.monotonic() < deadline:
                rclpy.spin_once(self, timeout_sec=0.05)
            if future.done() and future.result() is not None:
                answer = future.result()
                for key, value in spec_provenance(env_spec_from_message(answer), int(answer.seed)).items():
                    provenance.setdefault(key, value)
        self.destroy_client(client)
        obs_dim, act_dim = _dim(provenance, "dcur.observation_dim"), _dim(provenance, "dcur.action_dim")
        self.checker = TransitionCheck(obs_dim, act_dim, self.resolve_service_name("logger/record"))
        history = None
        if self.append:  # a continued bag: its followers may ask for its beginning
            from dcur_ros.bag import load_teacher_bag  # pulls in rosbags; only a resumed run needs it

            history = load_teacher_bag(self.out).arrays.check_from_zero(f"bag {self.out}")
        # The node flushes after each request; the writer's own flushes are a backstop.
        self.writer = BagWriter(self.out, provenance, overwrite=self.overwrite, append=self.append,
                                compression=self.compression, max_bag_size=self.max_bag_size,
                                flush_every=1000)
        self.recording = RecordedTransitions(self.writer.observation_dim, self.writer.action_dim)
        if history is not None:
            if len(history) != self.recorded:
                raise DcurError(f"bag {self.out}: {len(history)} transitions read back, "
                                f"{self.recorded} counted")
            self.recording.append(history)
        self.recorded_pub.publish(UInt64(data=self.recorded))
        self.create_service(Record, "logger/record", self._record)
        self.create_service(FetchRecorded, "logger/fetch", self._fetch)
        continued = f" (continuing {self.recorded} transitions)" if self.append else ""
        self.get_logger().info(f"recording logger/record requests under {self.get_namespace()} to {self.out}"
                               f"{continued}")

    def _counts(self) -> tuple[int, int, int]:
        """Return the next transition index, episode number and evaluation epoch the bag expects."""
        counts = self.writer.counts
        return counts[TRANSITIONS_TOPIC], counts[EPISODES_TOPIC], counts[EVALUATIONS_TOPIC] + 1

    def _record(self, request: Record.Request, response: Record.Response) -> Record.Response:
        response.token = self.tokens.token
        if not self.tokens.admits(request, "logger/record"):
            response.success, response.error = False, "refused: the request has not the run's token"
            return response
        if self.error is None and self.writer is not None:
            self.requests += 1
            try:
                self._write(request)
            except DcurError as exc:
                self.error = str(exc)
        response.success = self.error is None
        response.error = self.error or ""
        if self.writer is not None:
            response.transitions, response.episodes, response.evaluations = self._counts()
        return response

    def _write(self, request: Record.Request) -> None:
        """Write what the bag does not have yet, in order; refuse (DcurError) a request that leaves a gap."""
        next_transition, next_episode, next_evaluation = self._counts()
        arrays = batch_from_message(request.transitions)
        episodes, evaluations = list(request.episodes), list(request.evaluations)
        starts = ((arrays.first_index, next_transition, len(arrays), "transition index"),
                  (request.first_episode, next_episode, len(episodes), "episode number"),
                  (request.first_evaluation, next_evaluation, len(evaluations), "evaluation epoch"))
        for first, expected, count, what in starts:
            if count and first > expected:
                raise DcurError(f"{self.resolve_service_name('logger/record')}: {what} gap: expected "
                                f"{expected}, got {first}")
        if len(arrays) and arrays.first_index + len(arrays) > next_transition:
            new = arrays.take(np.arange(next_transition - arrays.first_index, len(arrays)), next_transition)
            self.checker.check(new)  # before anything is written: a bad row fails the logger
            now = time.time_ns()
            for transition in new.transitions():
                self.writer.write_transition(transition, now)
            self.recording.append(new)
        skipped = sum(max(0, expected - first) for first, expected, count, _ in starts if count)
        self.repeated += bool(skipped)
        for episode in episodes[max(0, next_episode - request.first_episode):]:
            self.writer.write_episode(episode_from_message(episode))
        for evaluation in evaluations[max(0, next_evaluation - request.first_evaluation):]:
            self.writer.write_evaluation(evaluation_from_message(evaluation))
        self.writer.flush()
        self.recorded_pub.publish(UInt64(data=self.recorded))

    def _fetch(self, request: FetchRecorded.Request,
               response: FetchRecorded.Response) -> FetchRecorded.Response:
        response.token = self.tokens.token
        response.success = self.writer is not None
        if self.writer is None:
            response.error = "the logger has not opened its bag yet"
            return response
        response.recorded, response.total = self.recorded, self.total
        response.provenance = json.dumps(self.writer.custom_data, sort_keys=True)
        first = int(request.first_index)
        fill_batch(response.batch, self.recording.take(first, first + int(request.max_count)))
        return response

    def summary(self) -> str:
        counts = self.writer.counts if self.writer is not None else {}
        parts = [f"{counts.get(topic, 0)} {name}" for name, topic in
                 (("transitions", TRANSITIONS_TOPIC), ("episodes", EPISODES_TOPIC),
                  ("evaluations", EVALUATIONS_TOPIC))]
        return (", ".join(parts) + f" ({self.requests} requests, {self.repeated} sent again, "
                f"{self.tokens.refused} refused)")

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def _dim(provenance: dict, key: str) -> int | None:
    """Return the dimension the environment's description (or provenance) states; None: from the data."""
    try:
        return int(provenance[key])
    except (KeyError, TypeError, ValueError):
        return None


def main(args: list[str] | None = None) -> int:
    """`python -m dcur_nodes.logger --ros-args ...` (or `ros2 run dcur_nodes logger`)."""
    return run_node("logger", _record_loop, args)


def _record_loop(stop: StopFlag) -> int:
    node = None
    try:
        node = LoggerNode()
        node.open_bag()
        stop.defer()  # the bag is open: from here on a signal closes it cleanly
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        while not stop and node.error is None and node.tokens.error is None:
            executor.spin_once(timeout_sec=0.1)
        recorded, summary = node.recorded, node.summary()
        node.close()
        error = node.error or node.tokens.error
        if error is not None:
            print(f"dcur logger: error: {error}; bag closed with {recorded} transitions",
                  file=sys.stderr, flush=True)
            return EXIT_CONTINUITY
        node.get_logger().info(f"closed {node.out} with {summary}")
        return 0
    finally:
        if node is not None:
            node.close()
        shutdown_ros(node)


if __name__ == "__main__":
    sys.exit(main())
