"""`TeacherRecording`: a running teacher's transitions, pulled from its logger as they are recorded.

A live player (`dcur_nodes.player` with `follow`) keeps one. At start it asks the teacher's
`logger/fetch` for the logger's description: `total` (the N its followers' curricula use),
the dims and the provenance. From then on it pulls every transition the logger has recorded,
a chunk a request, whenever the logger's latched `logger/recorded` count (or a poll every
`POLL_S`) says there is more, one request in flight, sent again after `RETRY_S` without a
reply. It never waits: the player answers its student from what has arrived.

The teacher may stop and come back (a killed teach run, resumed): its logger reloads the bag
and answers again, from index 0 if asked, so the recording carries on where it was. Once the
logger has gone for good (the teacher ended), what is missing is read from the teacher's bag,
if this machine can read it.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from dcur_interfaces.srv import FetchRecorded
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import UInt64

from dcur_nodes.common import LATCHED_QOS
from dcur_nodes.transport.exchange import RETRY_S, call, producer_name, require_one_server
from dcur_ros.bag.schema import decode_provenance, encode_provenance
from dcur_ros.errors import DcurError, NodeDied
from dcur_ros.messages import batch_from_message
from dcur_ros.messages.checks import TransitionCheck
from dcur_ros.transitions import RecordedTransitions

POLL_S = 1.0
"""How often the recording asks its logger for more without being told there is more."""


class TeacherRecording:
    """What the teacher in `namespace` has recorded so far, in `recording` (`RecordedTransitions`).

    `timeout_s` bounds the wait for the teacher's logger at start (0: forever). `bag` is where the
    teacher writes its bag ("" or unreadable here: only the logger can fill the recording).
    """

    def __init__(self, node: Node, namespace: str, timeout_s: float, bag: str = "",
                 chunk: int = 20_000) -> None:
        self.node = node
        self.namespace = namespace.rstrip("/") or "/"
        self.bag = bag
        self.chunk = int(chunk)
        self.client = node.create_client(FetchRecorded, f"{self.namespace.rstrip('/')}/logger/fetch")
        self.service = self.client.srv_name
        self.consumer = producer_name(node)
        self.token: str | None = None
        self.announced = 0
        """The logger's latest `logger/recorded` count."""
        self.last_growth = time.monotonic()
        """When the recording last grew (or the teacher was last heard from at start)."""
        self._pending: tuple[Any, float] | None = None
        self._last_ask = 0.0
        self.error: DcurError | None = None

        waited = time.monotonic()
        finished = None
        while not self.client.wait_for_service(timeout_sec=1.0):
            finished = self._finished_bag()
            if finished is not None:
                break
            if timeout_s > 0 and time.monotonic() - waited > timeout_s:
                raise NodeDied(f"no teacher's logger answered on {self.service} within {timeout_s:g} s")
            node.get_logger().info(f"waiting for the teacher's logger on {self.service}",
                                   throttle_duration_sec=10.0)
        if finished is not None:  # the teacher has ended: its bag is the whole recording
            self._describe(len(finished.arrays), encode_provenance(finished.provenance), finished.arrays)
            node.get_logger().info(f"the teacher in {self.namespace} has ended: playing its closed bag {bag}")
            return
        require_one_server(node, self.service, "player")  # whose recording would the student learn from?
        # The node's own executor comes later (the player's main loop): a private one for this first call.
        starter = SingleThreadedExecutor(context=node.context)
        starter.add_node(node)
        try:
            described = call(node, self.client, FetchRecorded.Request(consumer=self.consumer, first_index=0,
                                                                      max_count=0),
                             starter, None, timeout_s, "player")
        finally:
            starter.remove_node(node)
        if not described.success:
            raise DcurError(f"{self.service}: {described.error}")
        self.token = described.token
        self._describe(int(described.total), json.loads(described.provenance or "{}"))
        self.announced = int(described.recorded)
        announced = f"{self.namespace.rstrip('/')}/logger/recorded"
        node.create_subscription(UInt64, announced, self._on_announced, LATCHED_QOS)
        node.create_timer(0.05, self.pump)

    def _describe(self, total: int, custom_data: dict[str, str], arrays: Any = None) -> None:
        """Set the recording up: `total` transitions, the provenance `custom_data`, and `arrays` if given."""
        self.total = total
        if self.total <= 0:
            raise DcurError(f"the teacher's logger on {self.service} does not say how many transitions it "
                            "will record (its total is 0), so no curriculum can follow it")
        self.provenance_text = json.dumps(custom_data, sort_keys=True)
        self.provenance = decode_provenance(custom_data)
        self.observation_dim = int(self.provenance["dcur.observation_dim"])
        self.action_dim = int(self.provenance["dcur.action_dim"])
        self.recording = RecordedTransitions(self.observation_dim, self.action_dim)
        self.checker = TransitionCheck(self.observation_dim, self.action_dim,
                                       f"the recording on {self.service}")
        if arrays is not None:
            self._keep(arrays)

    @property
    def size(self) -> int:
        return self.recording.size

    def _on_announced(self, message: UInt64) -> None:
        self.announced = max(self.announced, int(message.data))

    def pump(self) -> None:
        """Ask for more if the logger has more (or has not been asked for a while); one request in flight."""
        if self.error is not None or self.size >= self.total:
            return
        now = time.monotonic()
        if self._pending is not None:
            if now - self._pending[1] < RETRY_S:
                return
            self.client.remove_pending_request(self._pending[0])  # unanswered: the logger may be gone
            self._pending = None
            self._read_bag()
            if self.size >= self.total:
                return
        if self.announced <= self.size and now - self._last_ask < POLL_S:
            return
        self._last_ask = now
        future = self.client.call_async(FetchRecorded.Request(consumer=self.consumer, first_index=self.size,
                                                              max_count=self.chunk))
        future.add_done_callback(self._on_reply)
        self._pending = (future, now)

    def _on_reply(self, future: Any) -> None:
        if self._pending is None or future is not self._pending[0]:
            return
        self._pending = None
        reply = future.result()
        if reply is None:
            return
        if not reply.success:
            self.error = DcurError(f"{self.service}: {reply.error}")
            return
        if reply.token != self.token:
            self.node.get_logger().info(f"the teacher's logger on {self.service} answers with a new run "
                                        "token "
                                        "(the teach run was started again)")
            self.token = reply.token
            require_one_server(self.node, self.service, "player")
        if int(reply.total) != self.total:
            self.error = DcurError(f"the teacher on {self.service} now says it records {reply.total} "
                                   f"transitions "
                                   f"in all, not {self.total}")
            return
        self.announced = max(self.announced, int(reply.recorded))
        arrays = batch_from_message(reply.batch)
        if len(arrays) and arrays.first_index == self.size:
            self._keep(arrays)
        self.pump()

    def _keep(self, arrays: Any) -> None:
        try:
            self.checker.check(arrays)  # before it is kept: a bad batch fails the player
            self.recording.append(arrays)
        except DcurError as exc:
            self.error = exc
            return
        self.last_growth = time.monotonic()

    def _finished_bag(self) -> Any:
        """Return the teacher's bag (`TeacherBag`) if it is closed and readable here, else None."""
        if not self.bag or not (Path(self.bag) / "metadata.yaml").is_file():
            return None
        from dcur_ros.bag import load_teacher_bag  # pulls in rosbags

        try:
            return load_teacher_bag(self.bag)
        except DcurError:
            return None  # not closed yet, or being rewritten: ask the logger again

    def _read_bag(self) -> None:
        """Take the rest from the teacher's closed bag, if readable here (the logger does not answer)."""
        finished = self._finished_bag()
        if finished is None:
            return
        arrays = finished.arrays
        if len(arrays) == self.total:
            start = self.size
            self._keep(arrays.take(np.arange(start, self.total), start))
            self.node.get_logger().info(f"read transitions {start} to {self.total - 1} from the teacher's "
                                        f"closed bag {self.bag}")

    def error_text(self, needed: int) -> str:
        """Why a student waiting for index `needed` - 1 gives up."""
        if self.error is not None:
            return str(self.error)
        waited = time.monotonic() - self.last_growth
        return (f"the teacher in {self.namespace} recorded nothing new for {waited:.0f} s ({self.size} of "
                f"{self.total} transitions; the student's window needs {needed}): gave up (follow_timeout)")

    def close(self) -> None:
        self.node.destroy_client(self.client)
