"""The player node: replays a teacher bag to a student, gated by the data curriculum.

Protocol (prefix `/dcur` by default):

* on start the player loads the bag and publishes, latched, on `{prefix}/player/info`
  a `CurriculumWindow` with step = low = high = released = 0, total = N and the
  canonical curriculum spec, so a student learns N before asking for data (after each
  answer the info repeats that answer, so a second student sees released > 0: one
  player serves one student run);
* a student publishes `StudentProgress{step=t}` on `{prefix}/student/progress` when it
  starts the block of updates at refresh step t;
* the player answers with every not-yet-released index below high(t) as
  `TransitionBatch` messages on `{prefix}/player/batches` (in order, in chunks), then
  `CurriculumWindow{step=t, low, high, released, total, curriculum}` on
  `{prefix}/player/window`. It never releases an index at or above the high of the
  latest announced step.

Batches are raw CDR built with numpy (`encode_batch` / `decode_batch`), since
building rclpy message objects for 1M transitions costs minutes.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

import numpy as np
import rclpy
from dcur_interfaces.msg import CurriculumWindow, StudentProgress, TransitionBatch
from dcur_nodes.common import DEFAULT_PREFIX, LATCHED_QOS, LOSSLESS_QOS, init_ros, shutdown_ros
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import LivelinessPolicy, QoSProfile

from dcur_ros.curriculum import Curriculum, CurriculumSchedule
from dcur_ros.errors import BagError, ContinuityError, DcurError
from dcur_ros.transitions import TransitionArrays

DEFAULT_CHUNK = 20_000
"""Transitions per batch message (~4.4 MB for Hopper); 20k beat 50k, 100k and 200k when measured."""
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
    batches: str
    window: str
    info: str
    progress: str

    @classmethod
    def under(cls, prefix: str) -> PlayerTopics:
        prefix = prefix.rstrip("/")
        return cls(
            batches=f"{prefix}/player/batches",
            window=f"{prefix}/player/window",
            info=f"{prefix}/player/info",
            progress=f"{prefix}/student/progress",
        )


# --------------------------------------------------------------------------- wire format
# TransitionBatch as XCDR1 little-endian: 4-byte encapsulation header, then the fields in
# .msg order; each primitive is aligned to its size relative to the payload start, and a
# sequence is a uint32 length followed by its elements (aligned to the element size).

CDR_HEADER = b"\x00\x01\x00\x00"
_HEADER_LEN = len(CDR_HEADER)
_FIXED = np.dtype([("first_index", "<u8"), ("count", "<u4"), ("observation_dim", "<u4"),
                   ("action_dim", "<u4")])
# (field, element dtype, elements per row: "1", "obs" or "act")
_SEQUENCES = (
    ("episode", np.dtype("<u4"), "1"),
    ("step", np.dtype("<u4"), "1"),
    ("observations", np.dtype("<f8"), "obs"),
    ("actions", np.dtype("<f8"), "act"),
    ("rewards", np.dtype("<f8"), "1"),
    ("next_observations", np.dtype("<f8"), "obs"),
    ("terminated", np.dtype("u1"), "1"),
    ("truncated", np.dtype("u1"), "1"),
)


def _align(pos: int, size: int) -> int:
    return (pos + size - 1) // size * size


def batch_layout(count: int, obs_dim: int, act_dim: int) -> tuple[list[tuple[int, int]], int]:
    """[(length offset, data offset)] per sequence field (payload-relative) and the payload size."""
    per_row = {"1": 1, "obs": obs_dim, "act": act_dim}
    pos = _FIXED.itemsize
    offsets = []
    for _name, dtype, width in _SEQUENCES:
        length_at = _align(pos, 4)
        elements = count * per_row[width]
        # Fast CDR aligns a sequence's elements only when there are some.
        data_at = _align(length_at + 4, dtype.itemsize) if elements else length_at + 4
        offsets.append((length_at, data_at))
        pos = data_at + elements * dtype.itemsize
    return offsets, pos


def encode_batch(arrays: TransitionArrays, start: int, stop: int) -> bytes:
    """Rows [start, stop) of `arrays` as the CDR bytes of one TransitionBatch."""
    count = stop - start
    obs_dim, act_dim = arrays.observation_dim, arrays.action_dim
    offsets, size = batch_layout(count, obs_dim, act_dim)
    buf = np.zeros(_HEADER_LEN + size, dtype=np.uint8)
    buf[:_HEADER_LEN] = np.frombuffer(CDR_HEADER, dtype=np.uint8)
    payload = buf[_HEADER_LEN:]
    fixed = np.array([(arrays.first_index + start, count, obs_dim, act_dim)], dtype=_FIXED)
    payload[: _FIXED.itemsize] = fixed.view(np.uint8)
    rows = slice(start, stop)
    for (name, dtype, _), (length_at, data_at) in zip(_SEQUENCES, offsets, strict=True):
        column = getattr(arrays, name)[rows]
        flat = np.ascontiguousarray(column, dtype=dtype).reshape(-1)
        payload[length_at : length_at + 4] = np.array([flat.size], dtype="<u4").view(np.uint8)
        payload[data_at : data_at + flat.nbytes] = flat.view(np.uint8)
    return buf.tobytes()


def decode_batch(data: bytes | memoryview) -> TransitionArrays:
    """A TransitionBatch's CDR bytes as arrays (views into `data`); ContinuityError if malformed."""
    if len(data) < _HEADER_LEN + _FIXED.itemsize or bytes(data[:2]) != CDR_HEADER[:2]:
        raise ContinuityError("TransitionBatch message is not little-endian CDR")
    fixed = np.frombuffer(data, dtype=_FIXED, count=1, offset=_HEADER_LEN)[0]
    count, obs_dim, act_dim = int(fixed["count"]), int(fixed["observation_dim"]), int(fixed["action_dim"])
    offsets, size = batch_layout(count, obs_dim, act_dim)
    if len(data) < _HEADER_LEN + size:
        raise ContinuityError(
            f"TransitionBatch at index {int(fixed['first_index'])} is truncated: "
            f"{len(data)} bytes for {count} rows"
        )
    per_row = {"1": 1, "obs": obs_dim, "act": act_dim}
    columns: dict[str, np.ndarray] = {}
    for (name, dtype, width), (length_at, data_at) in zip(_SEQUENCES, offsets, strict=True):
        length = int(np.frombuffer(data, dtype="<u4", count=1, offset=_HEADER_LEN + length_at)[0])
        if length != count * per_row[width]:
            raise ContinuityError(
                f"TransitionBatch at index {int(fixed['first_index'])}: {name} has {length} values, "
                f"expected {count * per_row[width]}"
            )
        column = np.frombuffer(data, dtype=dtype, count=length, offset=_HEADER_LEN + data_at)
        columns[name] = column.reshape(count, per_row[width]) if width != "1" else column
    return TransitionArrays(
        first_index=int(fixed["first_index"]),
        episode=columns["episode"],
        step=columns["step"],
        observations=columns["observations"],
        actions=columns["actions"],
        rewards=columns["rewards"],
        next_observations=columns["next_observations"],
        terminated=columns["terminated"].view(bool),
        truncated=columns["truncated"].view(bool),
    )


def window_msg(step: int, low: int, high: int, released: int, total: int,
               curriculum: str) -> CurriculumWindow:
    return CurriculumWindow(step=step, low=low, high=high, released=released, total=total,
                            curriculum=curriculum)


# --------------------------------------------------------------------------- the node


class PlayerNode(Node):
    def __init__(self, defaults: argparse.Namespace) -> None:
        super().__init__("player")
        self.declare_parameter("bag", defaults.bag)
        self.declare_parameter("curriculum", defaults.curriculum)
        self.declare_parameter("start_step", defaults.start_step)
        self.declare_parameter("refresh_every", defaults.refresh_every)
        self.declare_parameter("prefix", defaults.prefix)
        self.declare_parameter("chunk_size", defaults.chunk_size)
        self.declare_parameter("match_timeout_s", defaults.match_timeout_s)
        bag_path = str(self.get_parameter("bag").value)
        curriculum = Curriculum.parse(str(self.get_parameter("curriculum").value))
        start_step = int(self.get_parameter("start_step").value)
        refresh_every = int(self.get_parameter("refresh_every").value)
        self.chunk_size = int(self.get_parameter("chunk_size").value)
        self.match_timeout_s = float(self.get_parameter("match_timeout_s").value)
        if self.chunk_size < 1:
            raise DcurError(f"player chunk_size must be >= 1, got {self.chunk_size}")
        self.topics = PlayerTopics.under(str(self.get_parameter("prefix").value))

        from dcur_ros.bag import load_teacher_bag  # pulls in rosbags; only the player needs it

        bag = load_teacher_bag(bag_path)
        self.arrays = bag.arrays
        if len(self.arrays) == 0:
            raise BagError(f"bag {bag_path} has no transitions")
        if self.arrays.first_index != 0:
            raise ContinuityError(f"bag {bag_path} starts at index {self.arrays.first_index}, not 0")
        self.n = len(self.arrays)
        self.schedule = CurriculumSchedule(curriculum, self.n, start_step, refresh_every)
        self.spec = curriculum.spec
        self.released = 0

        self.batches_pub = self.create_publisher(TransitionBatch, self.topics.batches, LOSSLESS_QOS)
        self.window_pub = self.create_publisher(CurriculumWindow, self.topics.window, WINDOW_QOS)
        self.info_pub = self.create_publisher(CurriculumWindow, self.topics.info, INFO_QOS)
        self.create_subscription(StudentProgress, self.topics.progress, self._on_progress, LOSSLESS_QOS)
        self.info_pub.publish(window_msg(0, 0, 0, 0, self.n, self.spec))
        provenance = bag.provenance
        self.get_logger().info(
            f"bag {bag_path}: {self.n} transitions of {provenance.get('dcur.env_id', '?')} "
            f"(obs {self.arrays.observation_dim}, act {self.arrays.action_dim}); curriculum {self.spec}, "
            f"start_step {start_step}, refresh_every {refresh_every}, chunks of {self.chunk_size}; "
            f"topics under {self.topics.info.rsplit('/', 2)[0]}"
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
        low, high = self.schedule.window_at(step)
        self._wait_for_student()
        # The first answer always carries a batch (maybe empty) so the student can check dims at once.
        if self.released == 0 and high == 0:
            self.batches_pub.publish(encode_batch(self.arrays, 0, 0))
        while self.released < high:
            stop = min(high, self.released + self.chunk_size)
            self.batches_pub.publish(encode_batch(self.arrays, self.released, stop))
            self.released = stop
        answer = window_msg(step, low, high, self.released, self.n, self.spec)
        self.window_pub.publish(answer)
        # The latched info tells a student that joins later that this player is taken.
        self.info_pub.publish(answer)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--bag", required=True, help="the teacher's bag directory")
    parser.add_argument("--curriculum", default="all",
                        help="e.g. add:f=50K, add:p=800K,f=0, scale:c=1.1, all")
    parser.add_argument("--start-step", type=int, default=1000, help="student clock start (update_after)")
    parser.add_argument("--refresh-every", type=int, default=50, help="window refresh period (update_every)")
    parser.add_argument("--prefix", default=DEFAULT_PREFIX, help="topic prefix")
    parser.add_argument("--chunk-size", type=int, default=DEFAULT_CHUNK, help="transitions per batch message")
    parser.add_argument("--match-timeout-s", type=float, default=10.0,
                        help="how long to wait for the student's readers before releasing")


def main(args: argparse.Namespace, ros_args: list[str]) -> int:
    stop = init_ros(ros_args)
    node = None
    try:
        node = PlayerNode(args)
        executor = rclpy.executors.SingleThreadedExecutor()
        executor.add_node(node)
        while not stop:
            executor.spin_once(timeout_sec=0.1)
        return 0
    except DcurError as exc:
        print(f"dcur player: error: {exc}", file=sys.stderr)
        return 2
    finally:
        shutdown_ros(node)


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    known, rest = parser.parse_known_args()
    sys.exit(main(known, rest))
