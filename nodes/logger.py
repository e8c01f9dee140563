"""The logger node: records transitions, episodes and evaluations to an MCAP bag.

It subscribes with reliable, keep-all delivery and takes the messages as raw CDR
bytes, which go into the bag unchanged. Every transition's index is checked: a gap
or a duplicate is reported, the bag is closed (what was written stays readable),
and the node exits non-zero. SIGINT or SIGTERM closes the bag cleanly.
The number of transitions recorded is published on `logger/recorded` (and of
evaluations on `logger/evaluations_recorded`), so a driver can wait until everything
it produced is on disk. Topic names are relative to the node's namespace; the bag
always uses the canonical names /dcur/transitions, /dcur/episodes, /dcur/evaluations.
Parameters: see `dcur node logger --help`.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import rclpy
from dcur_interfaces.msg import EpisodeResult as EpisodeResultMsg
from dcur_interfaces.msg import EvaluationResult as EvaluationResultMsg
from dcur_interfaces.msg import Transition as TransitionMsg
from dcur_interfaces.srv import DescribeEnv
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
from rclpy.node import Node
from std_msgs.msg import UInt64

from dcur_ros import __version__
from dcur_ros.bag.schema import EPISODES_TOPIC, EVALUATIONS_TOPIC, TRANSITIONS_TOPIC
from dcur_ros.bag.writer import BagWriter
from dcur_ros.errors import DcurError
from dcur_ros.launch.nodes import LOGGER
from dcur_ros.run import spec_provenance
from dcur_ros.transitions import EnvSpec

EXIT_CONTINUITY = 3
STREAMS = {
    "transitions": (TransitionMsg, TRANSITIONS_TOPIC),
    "episodes": (EpisodeResultMsg, EPISODES_TOPIC),
    "evaluations": (EvaluationResultMsg, EVALUATIONS_TOPIC),
}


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
        self.describe_timeout = float(values["describe_timeout"])
        self.writer: BagWriter | None = None
        self.error: str | None = None
        self.recorded = 0
        self.evaluations_recorded = 0
        self._published_counts = (-1, -1)
        self.recorded_pub = self.create_publisher(UInt64, "logger/recorded", LATCHED_QOS)
        self.evaluations_pub = self.create_publisher(
            UInt64, "logger/evaluations_recorded", LATCHED_QOS)

    def open_bag(self, stop) -> None:
        """Ask the simulator for its spaces (if it answers), then open the bag."""
        provenance = {"dcur.version": __version__, "dcur.producer": "ros", **self.provenance}
        client = self.create_client(DescribeEnv, "sim/describe")
        if self.describe_timeout > 0 and client.wait_for_service(timeout_sec=self.describe_timeout):
            future = client.call_async(DescribeEnv.Request())
            deadline = time.monotonic() + self.describe_timeout
            while not future.done() and time.monotonic() < deadline and not stop:
                rclpy.spin_once(self, timeout_sec=0.05)
            if future.done() and future.result() is not None:
                answer = future.result()
                spec = EnvSpec(env_id=answer.env_id, observation_dim=int(answer.observation_dim),
                               action_dim=int(answer.action_dim),
                               action_low=tuple(float(x) for x in answer.action_low),
                               action_high=tuple(float(x) for x in answer.action_high),
                               max_episode_steps=int(answer.max_episode_steps))
                for key, value in spec_provenance(spec, int(answer.seed)).items():
                    provenance.setdefault(key, value)
        self.destroy_client(client)
        self.writer = BagWriter(self.out, provenance, overwrite=self.overwrite)
        for stream in self.streams:
            msg_type, bag_topic = STREAMS[stream]
            topic = stream
            self.create_subscription(
                msg_type, topic, self._make_callback(bag_topic), LOSSLESS_QOS, raw=True
            )
        self.create_timer(0.1, self._publish_recorded)
        self._publish_recorded()
        self.get_logger().info(f"recording {self.streams} under {self.get_namespace()} to {self.out}")

    def _make_callback(self, bag_topic: str):
        is_transition = bag_topic == TRANSITIONS_TOPIC
        is_evaluation = bag_topic == EVALUATIONS_TOPIC

        def record(data: bytes) -> None:
            if self.error is not None or self.writer is None:
                return
            try:
                self.writer.write_raw(bag_topic, data, time.time_ns())
            except DcurError as exc:
                self.error = f"{bag_topic}: {exc}"
                return
            if is_transition:
                self.recorded += 1
            elif is_evaluation:
                self.evaluations_recorded += 1

        return record

    def _publish_recorded(self) -> None:
        counts = (self.recorded, self.evaluations_recorded)
        if counts != self._published_counts:
            self.recorded_pub.publish(UInt64(data=self.recorded))
            self.evaluations_pub.publish(UInt64(data=self.evaluations_recorded))
            self._published_counts = counts

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None


def main(args: list[str] | None = None) -> int:
    """`python -m dcur_nodes.logger --ros-args ...` (or `ros2 run dcur_nodes logger`)."""
    return run_node("logger", _record, args)


def _record(stop: StopFlag) -> int:
    node = None
    try:
        node = LoggerNode()
        node.open_bag(stop)
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        while not stop and node.error is None:
            executor.spin_once(timeout_sec=0.1)
        if node.error is None:
            # Take what is already queued before closing.
            drain_until = time.monotonic() + 0.3
            while time.monotonic() < drain_until and node.error is None:
                executor.spin_once(timeout_sec=0.02)
        node.close()
        if node.error is not None:
            print(f"dcur logger: error: {node.error}; bag closed with {node.recorded} transitions",
                  file=sys.stderr, flush=True)
            return EXIT_CONTINUITY
        node.get_logger().info(f"closed {node.out} with {node.recorded} transitions")
        return 0
    finally:
        if node is not None:
            node.close()
        shutdown_ros(node)


if __name__ == "__main__":
    sys.exit(main())
