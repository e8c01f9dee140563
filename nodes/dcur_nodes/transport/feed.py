"""`PlayerFeed`: the student's side of the player protocol (a `StudentData`).

It checks the player's latched `PlayerInfo` (same curriculum, schedule and dims, not
taken), announces each refresh step on `student/progress`, and spins until that step's
window and every batch below its `high` have arrived, announcing the next step at once so
its data travels while the student trains. Batches are decoded with numpy straight into
`TeacherData`, whose `append` rejects gaps and duplicates. Flow control: it acknowledges
on `student/received`, asks for a resend on a gap (`student/resend`), repeats an
unanswered announcement after `REANNOUNCE_S`, and after a stall of this process waits up
to `PLAYER_LOST_GRACE_S` for the player's liveliness to come back (docs/reliability.md).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from dcur_interfaces.msg import CurriculumWindow, PlayerInfo, StudentProgress, TransitionBatch
from rclpy.event_handler import QoSLivelinessChangedInfo, SubscriptionEventCallbacks
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import UInt64

from dcur_nodes.common import LATCHED_QOS, LOSSLESS_QOS, StopFlag
from dcur_nodes.player import INFO_QOS, WINDOW_QOS, PlayerTopics
from dcur_nodes.transport.flow import StallWatch
from dcur_nodes.transport.integrity import guarded_subscription
from dcur_ros.buffers import TeacherData
from dcur_ros.cohort.schedule import curricula_spec, parse_curricula, union_schedule
from dcur_ros.errors import ContinuityError, DcurError, NodeDied
from dcur_ros.messages import decode_batch
from dcur_ros.messages.checks import TransitionCheck

REANNOUNCE_S = 2.0
"""A step announcement that got no answer (and no batch) for this long is sent again."""
PLAYER_LOST_GRACE_S = 10.0
"""How long the player may be lost (liveliness, or no publisher) before the feed gives up."""


def in_time_order(bag: str) -> bool:
    """Whether the episode and step numbers of the player's bag follow each other row by row.

    A reordered bag (`dcur data reorder`) keeps each tuple's original episode and step, so only
    sizes and finite values can be checked in its batches. The bag's metadata says so; a bag
    this process cannot read (a player on another machine) is taken to be in time order.
    """
    from dcur_ros.bag.reader import read_custom_data
    from dcur_ros.bag.schema import decode_provenance

    try:
        provenance = decode_provenance(read_custom_data(Path(bag)))
    except Exception:  # unreadable here, for whatever reason: the default applies
        return True
    return not provenance.get("dcur.reordered_by")


class PlayerFeed:
    """Teacher data from a player node, gated by the curriculum window of each refresh step.

    `expected_dims` is (observation_dim, action_dim) of the student's environment; a
    bag with other dims is refused at its first batch. `start_step` and `refresh_every`
    must be the player's (they define the refresh steps); each window the player sends
    is checked against this schedule. `window(t)` blocks only at a new refresh step.
    `executor` spins `node` (None: a private SingleThreadedExecutor). `end_step` is where the
    student's clock stops (epochs x steps_per_epoch): the feed looks ahead to no refresh step at or
    past it, so the player releases nothing the student will not sample (None: no end known).
    """

    def __init__(
        self,
        node: Node,
        executor: Executor | None,
        expected_dims: tuple[int, int],
        stop: StopFlag | None = None,
        *,
        start_step: int,
        refresh_every: int,
        curriculum: str | None = None,
        startup_timeout_s: float = 60.0,
        window_timeout_s: float = 60.0,
        end_step: int | None = None,
    ) -> None:
        self.node = node
        self.topics = PlayerTopics()
        self.obs_dim, self.act_dim = (int(d) for d in expected_dims)
        self.stop = stop if stop is not None else StopFlag()
        self.window_timeout_s = float(window_timeout_s)
        self.end_step = None if end_step is None else int(end_step)
        if executor is None:
            executor = SingleThreadedExecutor(context=node.context)
            executor.add_node(node)
        self.executor = executor

        self._info: PlayerInfo | None = None
        self._windows: dict[int, CurriculumWindow] = {}
        self._error: DcurError | None = None
        self._player_alive = False
        self._player_lost = False
        self._last_activity = time.monotonic()
        self.teacher: TeacherData | None = None
        self.wait_s = 0.0
        """Seconds spent in `window` waiting for the player."""
        self.refresh_steps = 0
        """Refresh steps `window` has answered."""

        liveliness = SubscriptionEventCallbacks(liveliness=self._on_liveliness)
        # Only the run's player may feed this student (transport.integrity); an intruder fails the feed.
        # Windows and batches must come from the node whose info the feed took.
        info_sub, info_guard = guarded_subscription(
            node, PlayerInfo, self.topics.info, self._on_info, INFO_QOS, "player", on_error=self._on_intruder,
            event_callbacks=liveliness)
        self._subscriptions = [
            info_sub,
            guarded_subscription(node, CurriculumWindow, self.topics.window, self._on_window, WINDOW_QOS,
                                 "player", on_error=self._on_intruder, follows=info_guard)[0],
            guarded_subscription(node, TransitionBatch, self.topics.batches, self._on_batch, LOSSLESS_QOS,
                                 "player", on_error=self._on_intruder, on_clean=self._ask_again,
                                 follows=info_guard, raw=True)[0],
        ]
        self.progress_pub = node.create_publisher(StudentProgress, self.topics.progress, LOSSLESS_QOS)
        self.received_pub = node.create_publisher(UInt64, self.topics.received, LATCHED_QOS)
        self.resend_pub = node.create_publisher(UInt64, self.topics.resend, LOSSLESS_QOS)
        self._lost_since: float | None = None
        self._asked_from = -1
        self._last_announce = time.monotonic()
        self.stall_watch = StallWatch.shared()

        self._spin_until(lambda: self._info is not None, startup_timeout_s,
                         f"no player answered on {self.topics.info} within {startup_timeout_s:g} s")
        info = self._info
        if info.released > 0:
            raise DcurError(
                f"the player on {self.topics.info} has already released {info.released} transitions "
                "to another student; restart the player for a new student run"
            )
        # One curriculum, or a cohort's (joined by ';'): then windows are the members' union.
        played = parse_curricula(info.curriculum)
        if curriculum is not None and set(parse_curricula(curriculum)) != set(played):
            raise DcurError(f"player plays curriculum {curricula_spec(played)}, but the student expects "
                            f"{curricula_spec(parse_curricula(curriculum))}")
        if (int(info.start_step), int(info.refresh_every)) != (int(start_step), int(refresh_every)):
            raise DcurError(f"the player refreshes the window every {info.refresh_every} steps from step "
                            f"{info.start_step}, the student every {refresh_every} from {start_step}: "
                            "update_after or update_every differ between player and student")
        if (int(info.observation_dim), int(info.action_dim)) != (self.obs_dim, self.act_dim):
            raise ContinuityError(
                f"the player's bag {info.bag} has obs_dim={info.observation_dim}, act_dim={info.action_dim}, "
                f"but the student's environment has obs_dim={self.obs_dim}, act_dim={self.act_dim}"
            )
        self.total = int(info.total)
        self.curriculum = curricula_spec(played)
        self.bag = str(info.bag)
        self.schedule = union_schedule(played, self.total, start_step, refresh_every)
        self.teacher = TeacherData(self.total, self.obs_dim, self.act_dim)
        self.checker = TransitionCheck(self.obs_dim, self.act_dim,
                                       f"player batch on {node.resolve_topic_name(self.topics.batches)}",
                                       in_time_order=in_time_order(info.bag))
        # Progress is volatile: announcing before the player's reader matched would lose it; and
        # the dead-player check counts window publishers, so the window writer must be known.
        self._spin_until(self._player_matched, startup_timeout_s,
                         f"the player on {self.topics.info} did not match {self.topics.progress} "
                         f"and {self.topics.window} within {startup_timeout_s:g} s")
        self._step: int | None = None
        self._announced: int | None = None
        self._window = (0, 0)

    # ------------------------------------------------------------------ StudentData

    def window(self, t: int) -> tuple[int, int]:
        """Return the window [low, high) at student step t, once every index below high has arrived."""
        step = self.schedule.refresh_step(t)
        if step == self._step:
            return self._window
        started = time.monotonic()
        if step != self._announced:
            self._announce(step)

        def arrived() -> bool:
            msg = self._windows.get(step)
            if msg is not None and self.teacher.size >= msg.released:
                return True
            now = time.monotonic()
            if now - max(self._last_activity, self._last_announce) > REANNOUNCE_S:
                self.progress_pub.publish(StudentProgress(step=step))  # the answer may have been lost
                self._last_announce = now
                self.node.get_logger().info(f"no answer to step {step} for {REANNOUNCE_S:g} s; announced "
                                            "it again")
            return False

        self._spin_until(arrived, None, f"the player did not answer step {step}")
        msg = self._windows.pop(step)
        low, high, released = int(msg.low), int(msg.high), int(msg.released)
        if self.teacher.size != released or high > released:
            raise ContinuityError(
                f"player window at step {step} is [{low}, {high}) with {released} released, "
                f"but {self.teacher.size} transitions arrived"
            )
        expected = self.schedule.window_at(step)
        if (low, high) != expected:
            raise DcurError(
                f"player window at step {step} is [{low}, {high}), the student's schedule says "
                f"{list(expected)}: start_step or refresh_every differ between player and student"
            )
        self._step, self._window = step, (low, high)
        self.wait_s += time.monotonic() - started
        self.refresh_steps += 1
        # The next step's data travels while this block trains; sampling stays inside (low, high).
        ahead = step + self.schedule.refresh_every
        if self.end_step is None or ahead < self.end_step:
            self._announce(ahead)
        return self._window

    def _announce(self, step: int) -> None:
        self.progress_pub.publish(StudentProgress(step=step))
        self._announced = step
        self._last_activity = self._last_announce = time.monotonic()

    def waited(self) -> str:
        """How long the student waited for the player's windows, for the log."""
        return (f"waited {self.wait_s:.2f} s in all for the player's windows of {self.refresh_steps} "
                f"refresh steps")

    def _player_matched(self) -> bool:
        return (self.progress_pub.get_subscription_count() > 0
                and self.node.count_publishers(self.topics.window) > 0
                and self.node.count_publishers(self.topics.batches) > 0)

    # ------------------------------------------------------------------ callbacks

    def _on_intruder(self, exc: DcurError) -> None:
        if self._error is None:
            self._error = exc

    def _ask_again(self) -> None:
        """After an intruder left (warn mode): what was dropped meanwhile, from the first index missing."""
        if self.teacher is not None:
            self.resend_pub.publish(UInt64(data=self.teacher.size))

    def _on_info(self, msg: PlayerInfo) -> None:
        self._info = msg
        self._last_activity = time.monotonic()

    def _on_window(self, msg: CurriculumWindow) -> None:
        self._windows[int(msg.step)] = msg
        self._last_activity = time.monotonic()

    def _on_batch(self, data: bytes) -> None:
        self._last_activity = time.monotonic()
        if self._error is not None:
            return
        try:
            arrays = decode_batch(data)
            if (arrays.observation_dim, arrays.action_dim) != (self.obs_dim, self.act_dim):
                raise ContinuityError(
                    f"the player's bag has obs_dim={arrays.observation_dim}, act_dim={arrays.action_dim}, "
                    f"but the student's environment has obs_dim={self.obs_dim}, act_dim={self.act_dim}"
                )
            if self.teacher is None:
                # Not for this student: the player releases only after it has our announcement, which
                # follows its info; a batch before that went to another student, and the info says so.
                return
            size = self.teacher.size
            end = arrays.first_index + len(arrays)
            if arrays.first_index > size and self.resend_pub.get_subscription_count() > 0:
                if self._asked_from != size:  # a gap: ask for what is missing, once per gap
                    self._asked_from = size
                    self.node.get_logger().warning(f"player batch at index {arrays.first_index}, expected "
                                                   f"{size}; asking the player to send again from {size}")
                    self.resend_pub.publish(UInt64(data=size))
                return
            if arrays.first_index < size and len(arrays):
                if end <= size:
                    return  # a batch sent again that is already here
                arrays = arrays.take(np.arange(size - arrays.first_index, len(arrays)), size)
            self.checker.check(arrays)  # before it is kept: a bad batch fails the feed and is never sampled
            self.teacher.append(arrays)
            if len(arrays):
                self.received_pub.publish(UInt64(data=self.teacher.size))
        except DcurError as exc:
            self._error = exc

    def _on_liveliness(self, info: QoSLivelinessChangedInfo) -> None:
        if info.alive_count > 0:
            self._player_alive = True
            self._player_lost = False
        elif self._player_alive:
            self._player_lost = True

    # ------------------------------------------------------------------ spinning

    def _spin_until(self, condition: Callable[[], bool], timeout_s: float | None, what: str) -> None:
        """Spin until `condition()`; NodeDied if the player is gone or silent too long."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            if self._error is not None:
                raise self._error
            if condition():
                return
            if self.stop:
                raise KeyboardInterrupt
            now = time.monotonic()
            lost = ""
            if self._player_lost:
                lost = f"player on {self.topics.info} stopped (liveliness lost)"
            elif (deadline is None and self._info is not None
                  and self.node.count_publishers(self.topics.window) == 0):
                lost = f"player on {self.topics.window} stopped (no publisher)"
            if not lost:
                self._lost_since = None
            elif not self._stalled_recently():
                raise NodeDied(f"{lost}: {what}")
            elif self._lost_since is None:
                self._lost_since = now  # only this process stalled, maybe: give discovery time
                self.node.get_logger().warning(
                    f"{lost}, but this process itself did not run for {self.stall_watch.last_stall_s:.0f} s; "
                    f"waiting up to {PLAYER_LOST_GRACE_S:g} s for discovery to find the player again")
            elif now - self._lost_since > PLAYER_LOST_GRACE_S:
                raise NodeDied(f"{lost}: {what}")
            if deadline is not None and now > deadline:
                raise NodeDied(what)
            if deadline is None and now - self._last_activity > self.window_timeout_s:
                raise NodeDied(f"player stopped: {what} within {self.window_timeout_s:g} s "
                               f"({self.teacher.size} transitions arrived)")
            self.executor.spin_once(timeout_sec=0.05)

    def _stalled_recently(self) -> bool:
        if self.stall_watch.recently_stalled(PLAYER_LOST_GRACE_S):
            return True
        time.sleep(2 * self.stall_watch.tick_s)  # a stall just ended may not have been ticked yet
        return self.stall_watch.recently_stalled(PLAYER_LOST_GRACE_S)

    def close(self) -> None:
        for subscription in self._subscriptions:
            self.node.destroy_subscription(subscription)
        for publisher in (self.progress_pub, self.received_pub, self.resend_pub):
            self.node.destroy_publisher(publisher)
