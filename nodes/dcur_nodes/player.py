"""The player node: replays a teacher bag to a student, gated by the data curriculum.

It publishes, latched, a `PlayerInfo` on `player/info` (N, curriculum, refresh schedule,
dims; `released` > 0 once it has answered, so one player serves one student). For each
`StudentProgress{step=t}` on `student/progress` it releases every index below high(t) as
`TransitionBatch` messages on `player/batches`, then answers `CurriculumWindow` on
`player/window`; it never releases past the high of the latest announced step. A cohort's
player plays its members' curricula joined by ';' and releases by their union. Flow
control: the student acknowledges on `student/received`, the player stays at most `window`
transitions ahead and releases again on `student/resend`, on a rematch, or on a repeated
announcement. The protocol: docs/ARCHITECTURE.md, "The gating protocol";
docs/reliability.md, "Flow control". Parameters: see `dcur node player --help`.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import rclpy
from dcur_interfaces.msg import CurriculumWindow, PlayerInfo, StudentProgress, TransitionBatch
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.qos import LivelinessPolicy, QoSProfile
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
from dcur_nodes.transport.integrity import guarded_subscription
from dcur_ros.cohort.schedule import curricula_spec, parse_curricula, union_schedule
from dcur_ros.errors import DcurError
from dcur_ros.launch.nodes import PLAYER
from dcur_ros.messages import encode_batch

LIVELINESS_LEASE_S = 1.0
"""A killed player is noticed after this long (DDS liveliness), not after discovery's 20 s."""


def _with_liveliness(qos: QoSProfile) -> QoSProfile:
    return QoSProfile(
        history=qos.history,
        depth=qos.depth,
        reliability=qos.reliability,
        durability=qos.durability,
        liveliness=LivelinessPolicy.AUTOMATIC,
        liveliness_lease_duration=Duration(seconds=LIVELINESS_LEASE_S),
    )


WINDOW_QOS = _with_liveliness(LOSSLESS_QOS)
INFO_QOS = _with_liveliness(LATCHED_QOS)


@dataclass(frozen=True)
class PlayerTopics:
    """The player protocol's names, relative to the namespace of the player and its student."""

    batches: str = "player/batches"
    window: str = "player/window"
    info: str = "player/info"
    progress: str = "student/progress"
    received: str = "student/received"
    resend: str = "student/resend"


# --------------------------------------------------------------------------- the node


class PlayerNode(Node):
    def __init__(self) -> None:
        super().__init__("player")
        values = declare_parameters(self, PLAYER.parameters)
        warn_undeclared(self)
        bag_path = str(require(values, "bag", "player"))
        # One curriculum, or a cohort's joined by ';' (released by their union: the largest high).
        curricula = parse_curricula(str(values["curriculum"]))
        start_step = int(values["start_step"])
        refresh_every = int(values["refresh_every"])
        self.chunk_size = int(values["chunk_size"])
        self.window = max(self.chunk_size, int(values["window"]))
        self.match_timeout_s = float(values["match_timeout"])
        if self.chunk_size < 1:
            raise DcurError(f"player chunk_size must be >= 1, got {self.chunk_size}")
        self.topics = PlayerTopics()

        from dcur_ros.bag import load_teacher_bag  # pulls in rosbags; only the player needs it

        bag = load_teacher_bag(bag_path)
        self.arrays = bag.arrays.check_from_zero(f"bag {bag_path}")
        self.n = len(self.arrays)
        self.schedule = union_schedule(curricula, self.n, start_step, refresh_every)
        self.spec = curricula_spec(curricula)
        self.released = 0
        self.acked = 0
        """Transitions the student has acknowledged (`student/received`)."""
        self.target: tuple[int, int, int] | None = None
        """(step, low, high) of the latest announced step, answered once `released` reaches high."""
        self.answered: tuple[int, int, int] | None = None
        provenance = bag.provenance
        self.info = PlayerInfo(
            total=self.n, released=0, curriculum=self.spec, start_step=start_step,
            refresh_every=refresh_every, observation_dim=self.arrays.observation_dim,
            action_dim=self.arrays.action_dim, env_id=str(provenance.get("dcur.env_id", "")), bag=bag_path,
        )

        self.batches_pub = self.create_publisher(
            TransitionBatch, self.topics.batches, LOSSLESS_QOS,
            event_callbacks=PublisherEventCallbacks(matched=self._on_matched))
        self.window_pub = self.create_publisher(CurriculumWindow, self.topics.window, WINDOW_QOS)
        self.info_pub = self.create_publisher(PlayerInfo, self.topics.info, INFO_QOS)
        # Only the run's student may steer the player (dcur_nodes.transport.integrity): an intruder fails it.
        guarded_subscription(self, StudentProgress, self.topics.progress, self._on_progress, LOSSLESS_QOS,
                             "student")
        guarded_subscription(self, UInt64, self.topics.received, self._on_received, LATCHED_QOS, "student")
        guarded_subscription(self, UInt64, self.topics.resend, self._on_resend, LOSSLESS_QOS, "student")
        self.info_pub.publish(self.info)
        self.get_logger().info(
            f"bag {bag_path}: {self.n} transitions of {self.info.env_id or '?'} "
            f"(obs {self.arrays.observation_dim}, act {self.arrays.action_dim}); curriculum {self.spec}, "
            f"start_step {start_step}, refresh_every {refresh_every}, chunks of {self.chunk_size}; "
            f"topics under {self.get_namespace()}"
        )

    def _wait_for_student(self) -> None:
        """Volatile samples published before the student's readers match are lost: wait for them."""
        deadline = time.monotonic() + self.match_timeout_s
        while (self.batches_pub.get_subscription_count() == 0
               or self.window_pub.get_subscription_count() == 0):
            if time.monotonic() > deadline:
                self.get_logger().warning("student readers not matched; publishing anyway")
                return
            time.sleep(0.01)

    def _on_progress(self, msg: StudentProgress) -> None:
        step = int(msg.step)
        if self.answered is not None and step == self.answered[0]:
            # The student asks again: it lost the answer (or batches). Send again what it lacks.
            self._rewind(self.acked, f"step {step} announced again")
            self.target = self.answered
            self.answered = None
            return
        low, high = self.schedule.window_at(step)
        self._wait_for_student()
        # The first answer always carries a batch (maybe empty) so the student can check dims at once.
        if self.released == 0 and high == 0:
            self.batches_pub.publish(encode_batch(self.arrays, 0, 0))
        self.target = (step, low, high)

    def _on_received(self, msg: UInt64) -> None:
        self.acked = max(self.acked, min(int(msg.data), self.released))

    def _on_resend(self, msg: UInt64) -> None:
        self._rewind(int(msg.data), "the student asked")

    def _on_matched(self, info) -> None:
        if info.total_count_change > 0 and self.released > self.acked:  # a (re)match
            self._rewind(self.acked, "the student's reader matched anew")
            if self.answered is not None and self.target is None:
                self.target, self.answered = self.answered, None

    def _rewind(self, index: int, why: str) -> None:
        index = max(0, min(index, self.released))
        if index < self.released:
            self.get_logger().warning(f"releasing again from index {index} ({self.released - index} "
                                      f"transitions; {why})")
            self.released = index

    def pump(self) -> bool:
        """Release what the latest step allows and the window permits; answer the step when done.

        Returns whether it is waiting for the student's acknowledgement.
        """
        if self.target is None:
            return False
        step, low, high = self.target
        while self.released < high:
            if self.released - self.acked >= self.window:
                return True
            stop = min(high, self.released + self.chunk_size)
            self.batches_pub.publish(encode_batch(self.arrays, self.released, stop))
            self.released = stop
        self.window_pub.publish(CurriculumWindow(step=step, low=low, high=high, released=self.released,
                                                 total=self.n, curriculum=self.spec))
        # The latched info tells a student that joins later that this player is taken.
        self.info.released = self.released
        self.info_pub.publish(self.info)
        self.answered, self.target = self.target, None
        return False


def main(args: list[str] | None = None) -> int:
    """`python -m dcur_nodes.player --ros-args ...` (or `ros2 run dcur_nodes player`)."""
    def body(stop: StopFlag) -> None:
        node = None
        try:
            node = PlayerNode()
            executor = rclpy.executors.SingleThreadedExecutor()
            executor.add_node(node)
            stop.defer()
            while not stop:
                executor.spin_once(timeout_sec=0.01 if node.pump() else 0.1)
                node.pump()
        finally:
            shutdown_ros(node)

    return run_node("player", body, args)


if __name__ == "__main__":
    sys.exit(main())
