"""The logger node: records transitions, episodes and evaluations to an MCAP bag, losing nothing.

It subscribes with reliable, keep-all delivery and writes the messages' raw CDR bytes into
the bag unchanged, under the canonical names /dcur/transitions, /dcur/episodes and
/dcur/evaluations whatever the run's namespace. Keep-all QoS alone loses data when a node
stalls, so every stream is acknowledged end to end: the logger checks each message's
sequence number, drops duplicates, asks for a resend at a gap (`logger/resend/<stream>`,
failing if it is not repaired within `repair_timeout`), and after each flush publishes,
latched, how much is on disk (`logger/*recorded`). The protocol and why it is needed:
docs/reliability.md, "Flow control". SIGINT or SIGTERM closes the bag cleanly; with `append`
it continues a closed bag in a new storage file (a resumed run). Parameters: see
`dcur node logger --help`.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from dcur_interfaces.msg import EpisodeResult as EpisodeResultMsg
from dcur_interfaces.msg import EvaluationResult as EvaluationResultMsg
from dcur_interfaces.msg import Transition as TransitionMsg
from dcur_interfaces.srv import DescribeEnv
from rclpy.node import Node
from std_msgs.msg import UInt64

from dcur_nodes.common import (
    LATCHED_QOS,
    LOSSLESS_QOS,
    StopFlag,
    declare_parameters,
    require,
    run_node,
    shutdown_ros,
    warn_undeclared,
)
from dcur_nodes.transport.flow import ACK_TOPICS, RESEND_TOPICS, expected_after
from dcur_nodes.transport.integrity import guarded_subscription, require_one_server
from dcur_ros import __version__
from dcur_ros.bag.schema import EPISODES_TOPIC, EVALUATIONS_TOPIC, TOPIC_TYPES, TRANSITIONS_TOPIC
from dcur_ros.bag.writer import BagWriter
from dcur_ros.errors import DcurError
from dcur_ros.launch.nodes import LOGGER
from dcur_ros.messages import (
    env_spec_from_message,
    peek_transition,
    sequence_number,
    transition_dtype,
    transition_payload_size,
)
from dcur_ros.messages.checks import InvalidTransition, TransitionCheck
from dcur_ros.provenance import spec_provenance

EXIT_CONTINUITY = 3
DRAIN_QUIET_S = 0.3
DRAIN_MAX_S = 10.0
"""On SIGINT the logger keeps taking messages until none came for DRAIN_QUIET_S (at most DRAIN_MAX_S)."""
ACK_PERIOD_S = 0.1
NACK_REPEAT_S = 1.0
"""A gap that is still open is asked for again after this long."""
STREAMS = {
    "transitions": (TransitionMsg, TRANSITIONS_TOPIC),
    "episodes": (EpisodeResultMsg, EPISODES_TOPIC),
    "evaluations": (EvaluationResultMsg, EVALUATIONS_TOPIC),
}
PRODUCERS = {"transitions": "simulator", "episodes": "simulator", "evaluations": "teacher"}
"""The node each stream is expected from (in the logger's namespace); see dcur_nodes.transport.integrity."""
_WHAT = {"transitions": "transition index", "episodes": "episode number", "evaluations": "evaluation epoch"}


@dataclass
class Stream:
    """The receiving side of one stream."""

    name: str
    bag_topic: str
    recorded: int = 0
    acked: int = -1
    duplicates: int = 0
    gap_since: float | None = None
    gap_got: int = 0
    last_nack: float = 0.0
    nacks: int = 0

    @property
    def expected(self) -> int:
        return expected_after(self.name, self.recorded)


class LoggerNode(Node):
    def __init__(self) -> None:
        super().__init__("logger")
        values = declare_parameters(self, LOGGER.parameters)
        warn_undeclared(self)
        self.out = Path(require(values, "out", "logger"))
        self.streams = list(values["streams"])
        unknown = sorted(set(self.streams) - set(STREAMS))
        if unknown:
            raise DcurError(f"unknown streams {unknown}; choose from {sorted(STREAMS)}")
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
        self.ack_every = max(1, int(values["ack_every"]))
        self.repair_timeout = float(values["repair_timeout"])
        self.writer: BagWriter | None = None
        self.error: str | None = None
        self.state = {name: Stream(name, STREAMS[name][1]) for name in STREAMS}
        self._unacked = 0
        self.received = 0
        self.ack_pubs = {name: self.create_publisher(UInt64, topic, LATCHED_QOS)
                         for name, topic in ACK_TOPICS.items()}
        self.resend_pubs = {name: self.create_publisher(UInt64, RESEND_TOPICS[name], LOSSLESS_QOS)
                            for name in self.streams}

    @property
    def recorded(self) -> int:
        return self.state["transitions"].recorded

    def open_bag(self) -> None:
        """Ask the simulator for its spaces (if it answers), then open (or continue) the bag."""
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
        self.checker = TransitionCheck(obs_dim, act_dim,
                                       self.resolve_topic_name("transitions"))
        # The node flushes (and then acknowledges) itself; the writer's own flushes are a backstop.
        self.writer = BagWriter(self.out, provenance, overwrite=self.overwrite, append=self.append,
                                compression=self.compression, max_bag_size=self.max_bag_size,
                                flush_every=max(self.ack_every, 1000))
        for state in self.state.values():
            state.recorded = self.writer.counts[state.bag_topic]
        for stream in self.streams:
            msg_type, _ = STREAMS[stream]
            guarded_subscription(self, msg_type, stream, self._make_callback(stream), LOSSLESS_QOS,
                                 PRODUCERS[stream], on_error=self._on_intruder,
                                 on_clean=self._make_on_clean(stream), raw=True)
        self.create_timer(ACK_PERIOD_S, self._on_timer)
        self.flush_and_acknowledge()
        continued = f" (continuing {self.recorded} transitions)" if self.append else ""
        self.get_logger().info(f"recording {self.streams} under {self.get_namespace()} to {self.out}"
                               f"{continued}")

    def _on_intruder(self, exc: DcurError) -> None:
        if self.error is None:
            self.error = str(exc)

    def _make_on_clean(self, stream: str):
        def ask_again() -> None:
            # What the intruder's presence made us drop: the producer still holds it, unacknowledged.
            if self.error is None:
                self.resend_pubs[stream].publish(UInt64(data=self.state[stream].expected))

        return ask_again

    def _make_callback(self, stream: str):
        state = self.state[stream]

        def record(data: bytes) -> None:
            if self.error is not None or self.writer is None:
                return
            self.received += 1
            try:
                number = sequence_number(TOPIC_TYPES[state.bag_topic], data)
                if number < state.expected:
                    state.duplicates += 1
                    return
                if number > state.expected:
                    self._gap(state, number)
                    return
                if stream == "transitions":
                    self.check_transition(data)
                self.writer.write_raw(state.bag_topic, data, time.time_ns())
            except InvalidTransition as exc:
                self.error = str(exc)
                return
            except DcurError as exc:
                self.error = f"{state.bag_topic}: {exc}"
                return
            state.recorded += 1
            if state.gap_since is not None:
                self.get_logger().info(f"{stream}: gap closed at {_WHAT[stream]} {number} after "
                                       f"{time.monotonic() - state.gap_since:.1f} s")
                state.gap_since = None
            self._unacked += 1
            if self._unacked >= self.ack_every or stream == "evaluations":
                self.flush_and_acknowledge()

        return record

    def check_transition(self, data: bytes) -> None:
        """Refuse (InvalidTransition, a DcurError) a transition that is not the environment's next one."""
        _, obs_dim, act_dim = peek_transition(data)
        size = transition_payload_size(obs_dim, act_dim)
        row = np.frombuffer(bytes(data[:size]), dtype=transition_dtype(obs_dim, act_dim))
        self.checker.check_rows(int(row["index"][0]), row["episode"], row["step"], row["observation"],
                                row["action"], row["reward"], row["next_observation"])

    def _gap(self, state: Stream, got: int) -> None:
        """Handle a message beyond the next expected one: ask the producer to re-send, or fail."""
        what = f"{_WHAT[state.name]} gap: expected {state.expected}, got {got}"
        # Asked even while no producer listens yet: after a rematch, the stream's reader may match
        # before this resend publisher does. A gap still open after repair_timeout fails the logger.
        now = time.monotonic()
        if state.gap_since is None:
            state.gap_since = now
            state.gap_got = got
            self.get_logger().warning(f"{state.name}: {what}; asking the producer to send again from "
                                      f"{state.expected}")
        if now - state.last_nack >= NACK_REPEAT_S:
            self.resend_pubs[state.name].publish(UInt64(data=state.expected))
            state.last_nack = now
            state.nacks += 1

    def _on_timer(self) -> None:
        if self._unacked:
            self.flush_and_acknowledge()
        now = time.monotonic()
        for state in self.state.values():
            if state.gap_since is None or self.error is not None:
                continue
            if now - state.gap_since > self.repair_timeout:
                unheard = self.resend_pubs[state.name].get_subscription_count() == 0
                self.error = (f"{state.bag_topic}: {_WHAT[state.name]} gap: expected {state.expected}, "
                              f"got {state.gap_got}; not repaired within {self.repair_timeout:g} s"
                              + (f" (no producer listens on {RESEND_TOPICS[state.name]})" if unheard else ""))
            elif now - state.last_nack >= NACK_REPEAT_S:
                self.resend_pubs[state.name].publish(UInt64(data=state.expected))
                state.last_nack = now
                state.nacks += 1

    def flush_and_acknowledge(self) -> None:
        """Hand what was written to the OS, then publish the counts on disk."""
        if self.writer is None or self.writer.closed:
            return
        self.writer.flush()
        self._unacked = 0
        for name, state in self.state.items():
            if state.recorded != state.acked:
                self.ack_pubs[name].publish(UInt64(data=state.recorded))
                state.acked = state.recorded

    def summary(self) -> str:
        parts = [f"{s.recorded} {name}" for name, s in self.state.items()]
        repaired = [f"{s.nacks} re-send request(s) and {s.duplicates} duplicate(s) on {name}"
                    for name, s in self.state.items() if s.nacks or s.duplicates]
        return ", ".join(parts) + (f" ({'; '.join(repaired)})" if repaired else "")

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
    return run_node("logger", _record, args)


def _record(stop: StopFlag) -> int:
    node = None
    try:
        node = LoggerNode()
        node.open_bag()
        stop.defer()  # the bag is open: what arrives from here on is drained and written
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        while not stop and node.error is None:
            executor.spin_once(timeout_sec=0.1)
        if node.error is None:
            # Take what is already queued before closing: until nothing came for DRAIN_QUIET_S.
            deadline = time.monotonic() + DRAIN_MAX_S
            quiet_since, seen = time.monotonic(), node.received
            while node.error is None and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.02)
                if node.received != seen:
                    quiet_since, seen = time.monotonic(), node.received
                elif time.monotonic() - quiet_since > DRAIN_QUIET_S:
                    break
        node.close()
        if node.error is not None:
            print(f"dcur logger: error: {node.error}; bag closed with {node.recorded} transitions",
                  file=sys.stderr, flush=True)
            return EXIT_CONTINUITY
        node.get_logger().info(f"closed {node.out} with {node.summary()}")
        return 0
    finally:
        if node is not None:
            node.close()
        shutdown_ros(node)


if __name__ == "__main__":
    sys.exit(main())
