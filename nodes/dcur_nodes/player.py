"""The player node: replays a teacher bag to a student, gated by the data curriculum.

It serves `player/fetch` (pull: the student asks for what it needs, when it needs it). A
request names the student's refresh step t and the first index it lacks; the reply carries
the player's `PlayerInfo` (N, curriculum, refresh schedule, dims), the window C(t) and the
transitions from that index below high(t), at most `chunk_size`. The reply depends only on
the request, so a request sent again is answered the same and the student keeps nothing
twice; the player never releases past the high of a step the student asked for, and a
stalled student is simply not asked for anything. One player serves one student: the first
that is given data. A cohort's player plays its members' curricula joined by ';' and
releases by their union. A request without the run's token is refused
(docs/reliability.md).

With `follow` (a running teacher's namespace) it plays that teacher's recording as it grows
(`dcur_nodes.transport.follow`) instead of a bag: a live student (docs/live.md). Its N is the
total the teacher will record, so its windows are the finished bag's; a reply then carries
the transitions below high that have arrived (`window.released` says how far that is), and
the student asks again. A curriculum that looks ahead is refused. Parameters: see
`dcur node player --help`.
"""

from __future__ import annotations

import json
import sys
import time

import rclpy
from dcur_interfaces.msg import CurriculumWindow, PlayerInfo
from dcur_interfaces.srv import FetchBatch
from rclpy.node import Node

from dcur_nodes.common import StopFlag, declare_parameters, refuse_undeclared, require, run_node, shutdown_ros
from dcur_nodes.transport.exchange import TokenCheck
from dcur_ros.bag.schema import encode_provenance
from dcur_ros.cohort.schedule import curricula_spec, parse_curricula, union_schedule
from dcur_ros.errors import DcurError
from dcur_ros.launch.nodes import PLAYER
from dcur_ros.messages import fill_batch
from dcur_ros.transitions import RecordedTransitions

FETCH = "player/fetch"


class PlayerNode(Node):
    def __init__(self) -> None:
        super().__init__("player")
        values = declare_parameters(self, PLAYER.parameters)
        refuse_undeclared(self)
        self.follows = str(values["follow"])
        self.follow_timeout = float(values["follow_timeout"])
        bag_path = str(values["bag"]) if self.follows else str(require(values, "bag", "player"))
        # One curriculum, or a cohort's joined by ';' (released by their union: the largest high).
        curricula = parse_curricula(str(values["curriculum"]))
        start_step = int(values["start_step"])
        refresh_every = int(values["refresh_every"])
        self.chunk_size = int(values["chunk_size"])
        if self.chunk_size < 1:
            raise DcurError(f"player chunk_size must be >= 1, got {self.chunk_size}")

        self.live: TeacherRecording | None = None
        if self.follows:
            ahead = [c.spec for c in curricula if c.looks_ahead]
            if ahead:
                raise DcurError(f"curriculum {', '.join(ahead)} looks ahead of the teacher, so it cannot "
                                f"follow "
                                f"{self.follows}; learn from the finished bag")
            from dcur_nodes.transport.follow import TeacherRecording

            self.live = TeacherRecording(self, self.follows, self.follow_timeout, bag_path, self.chunk_size)
            self.recording, self.n, provenance = self.live.recording, self.live.total, self.live.provenance
            provenance_text, source = self.live.provenance_text, f"the teacher in {self.follows}"
        else:
            from dcur_ros.bag import load_teacher_bag  # pulls in rosbags; only the player needs it

            bag = load_teacher_bag(bag_path)
            arrays = bag.arrays.check_from_zero(f"bag {bag_path}")
            self.recording = RecordedTransitions(arrays.observation_dim, arrays.action_dim)
            self.recording.append(arrays)
            self.n, provenance = len(arrays), bag.provenance
            provenance_text = json.dumps(encode_provenance(provenance), sort_keys=True)
            source = f"bag {bag_path}"
        self.schedule = union_schedule(curricula, self.n, start_step, refresh_every)
        self.spec = curricula_spec(curricula)
        self.consumer = ""
        """The student this player serves: the first one given data."""
        self.info = PlayerInfo(
            total=self.n, released=0, curriculum=self.spec, start_step=start_step,
            refresh_every=refresh_every, observation_dim=self.recording.observation_dim,
            action_dim=self.recording.action_dim, env_id=str(provenance.get("dcur.env_id", "")), bag=bag_path,
            follows=self.follows, provenance=provenance_text,
        )
        self.tokens = TokenCheck(self)
        self.create_service(FetchBatch, FETCH, self._fetch)
        self.get_logger().info(
            f"{source}: {self.n} transitions of {self.info.env_id or '?'} "
            f"(obs {self.recording.observation_dim}, act {self.recording.action_dim}); "
            f"curriculum {self.spec}, "
            f"start_step {start_step}, refresh_every {refresh_every}, chunks of {self.chunk_size}; "
            f"serving {self.resolve_service_name(FETCH)}"
        )

    def _fetch(self, request: FetchBatch.Request, response: FetchBatch.Response) -> FetchBatch.Response:
        response.token = self.tokens.token
        if not self.tokens.admits(request, FETCH):
            response.success, response.error = False, "refused: the request has not the run's token"
            return response
        if self.info.released > 0 and request.consumer != self.consumer:
            response.success = False
            response.error = (f"the player on {self.resolve_service_name(FETCH)} has already released "
                              f"{self.info.released} transitions to another student; restart the player for "
                              "a new student run")
            return response
        try:
            low, high = self.schedule.window_at(int(request.step))
        except DcurError as exc:
            response.success, response.error = False, str(exc)
            return response
        available = min(high, self.recording.size)
        if available < high and not self._teacher_alive(high):
            response.success, response.error = False, self.live.error_text(high)
            return response
        stop = min(available, int(request.first_index) + self.chunk_size)
        start = min(int(request.first_index), stop)
        if stop > start:
            self.consumer = request.consumer
            self.info.released = max(int(self.info.released), stop)
        response.success = True
        response.info = self.info
        response.window = CurriculumWindow(step=int(request.step), low=low, high=high, released=available,
                                           total=self.n, curriculum=self.spec)
        fill_batch(response.batch, self.recording.take(start, stop))
        return response

    def _teacher_alive(self, needed: int) -> bool:
        """Whether a live player's student may go on waiting for index `needed` - 1 (follow_timeout)."""
        live = self.live
        if live.error is not None:
            return False
        waited = time.monotonic() - live.last_growth
        self.get_logger().info(f"waiting for {self.follows}: {live.size} of {self.n} transitions recorded, "
                               f"the "
                               f"student's window needs {needed}", throttle_duration_sec=10.0)
        return self.follow_timeout <= 0 or waited <= self.follow_timeout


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
                executor.spin_once(timeout_sec=0.1)
                node.tokens.raise_error()
        finally:
            shutdown_ros(node)

    return run_node("player", body, args)


if __name__ == "__main__":
    sys.exit(main())
