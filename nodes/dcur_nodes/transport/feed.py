"""`PlayerFeed`: the student's side of `player/fetch` (a `StudentData`).

At start it asks the player for its `PlayerInfo` and checks it (same curriculum, schedule and
dims). At each refresh step it asks for the step's window and every transition below its high
it lacks, a chunk a request, and keeps them with numpy in `TeacherData`, whose `append`
rejects gaps and duplicates. Once a step is answered it asks for the next step's data at
once, one request in flight, answered while the student trains (the reply is taken whenever
the node's executor spins). A request unanswered for `exchange.RETRY_S` is sent again,
unchanged; the player answers it the same, and what is already here is not kept twice.

A live player (one that follows a running teacher) may answer with less than the window
needs, as far as the teacher has recorded (`window.released`); the feed then asks again
every `LIVE_POLL_S` and says in the log that it waits for the teacher. Waiting draws on no
random stream, so the student's results are those from the finished bag.
"""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np
from dcur_interfaces.srv import FetchBatch
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.node import Node

from dcur_nodes.common import StopFlag
from dcur_nodes.transport.exchange import RETRY_S, IntruderError, intruder_policy, producer_name, run_token
from dcur_ros.bag.schema import decode_provenance
from dcur_ros.buffers import TeacherData
from dcur_ros.cohort.schedule import curricula_spec, parse_curricula, union_schedule
from dcur_ros.errors import ContinuityError, DcurError, NodeDied
from dcur_ros.messages import batch_from_message
from dcur_ros.messages.checks import TransitionCheck

NOTHING = 2**64 - 1
"""A first index past any bag: a request for the info and the window alone."""
LIVE_POLL_S = 0.05
"""How soon a feed asks a live player again when the teacher has not yet recorded what it needs."""


class PlayerFeed:
    """Teacher data from a player node, gated by the curriculum window of each refresh step.

    `expected_dims` is (observation_dim, action_dim) of the student's environment; a
    bag with other dims is refused at start. `start_step` and `refresh_every`
    must be the player's (they define the refresh steps); each window the player sends
    is checked against this schedule. `window(t)` blocks only at a new refresh step.
    `executor` spins `node` (None: a private SingleThreadedExecutor). `end_step` is where the
    student's clock stops (epochs x steps_per_epoch): the feed asks for no refresh step at or
    past it, so the player releases nothing the student will not sample (None: no end known).
    The player is taken for gone when no reply came for `window_timeout_s` while the graph
    lists no server of `player/fetch`.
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
        startup_timeout_s: float | None = 60.0,
        window_timeout_s: float = 60.0,
        end_step: int | None = None,
    ) -> None:
        self.node = node
        self.obs_dim, self.act_dim = (int(d) for d in expected_dims)
        self.stop = stop if stop is not None else StopFlag()
        self.window_timeout_s = float(window_timeout_s)
        self.end_step = None if end_step is None else int(end_step)
        if executor is None:
            executor = SingleThreadedExecutor(context=node.context)
            executor.add_node(node)
        self.executor = executor
        self.token, self.policy = run_token(node), intruder_policy(node)
        self.consumer = producer_name(node)
        self.client = node.create_client(FetchBatch, "player/fetch")
        self.service = node.resolve_service_name("player/fetch")
        self.teacher: TeacherData | None = None
        self.wait_s = 0.0
        """Seconds spent in `window` waiting for the player."""
        self.refresh_steps = 0
        """Refresh steps `window` has answered."""
        self._pending: tuple[FetchBatch.Request, list[Any], float] | None = None
        """The request in flight: the request, its copies' futures, when it was last sent."""
        self._windows: dict[int, tuple[int, int]] = {}
        self._target: int | None = None
        self._error: DcurError | None = None
        self._last_reply = time.monotonic()
        self._ask_after = 0.0
        """A live player has released less than the target window needs: do not ask again before this."""

        if not self.client.wait_for_service(timeout_sec=startup_timeout_s):
            raise NodeDied(f"no player answered on {self.service} within {startup_timeout_s:g} s")
        self._send(int(start_step), NOTHING)
        self._spin_until(lambda: self._pending is None, f"the player's info on {self.service}")
        info = self._info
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
        self.follows = str(info.follows)
        """The teacher namespace a live player follows ("" for a finished bag)."""
        self.provenance = decode_provenance(json.loads(info.provenance or "{}"))
        """The teacher data's provenance as the player announces it (empty: a player that says none)."""
        self.schedule = union_schedule(played, self.total, start_step, refresh_every)
        self.teacher = TeacherData(self.total, self.obs_dim, self.act_dim)
        # A reordered bag (`dcur data reorder`) keeps each tuple's own episode and step, so only sizes
        # and finite values can be checked in its batches; its provenance says so.
        self.checker = TransitionCheck(self.obs_dim, self.act_dim, f"player batch on {self.service}",
                                       in_time_order=not self.provenance.get("dcur.reordered_by"))
        self._windows.clear()
        self._step: int | None = None
        self._window = (0, 0)

    # ------------------------------------------------------------------ StudentData

    def window(self, t: int) -> tuple[int, int]:
        """Return the window [low, high) at student step t, once every index below high has arrived."""
        step = self.schedule.refresh_step(t)
        if step == self._step:
            return self._window
        started = time.monotonic()
        self._target = step
        self._pump()
        self._spin_until(lambda: self._arrived(step), f"the player's answer to step {step}")
        low, high = self._windows.pop(step)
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
            self._target = ahead
            self._pump()
        return self._window

    def waited(self) -> str:
        """How long the student waited for the player's windows, for the log."""
        return (f"waited {self.wait_s:.2f} s in all for the player's windows of {self.refresh_steps} "
                f"refresh steps")

    def _arrived(self, step: int) -> bool:
        window = self._windows.get(step)
        return window is not None and self.teacher.size >= window[1]

    # ------------------------------------------------------------------ the exchange

    def _pump(self) -> None:
        """Ask for what the target step still lacks, unless a request is in flight."""
        if self._pending is not None or self._target is None or self._error is not None:
            return
        step = self._target
        window = self._windows.get(step)
        if window is not None and self.teacher.size >= window[1]:
            return
        if time.monotonic() < self._ask_after:
            return
        self._send(step, self.teacher.size)

    def _send(self, step: int, first_index: int) -> None:
        request = FetchBatch.Request(token=self.token, consumer=self.consumer, step=step,
                                     first_index=first_index)
        self._pending = (request, [], 0.0)
        self._resend()

    def _resend(self) -> None:
        request, futures, _ = self._pending
        future = self.client.call_async(request)
        future.add_done_callback(self._on_reply)
        futures.append(future)
        self._pending = (request, futures, time.monotonic())

    def _on_reply(self, future: Any) -> None:
        if self._pending is None or future not in self._pending[1]:
            return  # a reply to a copy of a request already answered
        request, futures, _ = self._pending
        reply = future.result()
        self._last_reply = time.monotonic()
        if reply is None or (self.token and reply.token != self.token):
            futures.remove(future)
            text = f"intruder on {self.service}: a reply without the run's token (a second server?)"
            if reply is not None and self.policy == "fail":
                self._error = IntruderError(text)
            elif reply is not None:
                self.node.get_logger().warning(f"{text}; ignored", throttle_duration_sec=1.0)
            return
        for other in futures:
            if other is not future and not other.done():
                self.client.remove_pending_request(other)
        self._pending = None
        try:
            self._take(request, reply)
        except DcurError as exc:
            self._error = exc
            return
        self._pump()

    def _take(self, request: FetchBatch.Request, reply: FetchBatch.Response) -> None:
        if not reply.success:
            raise DcurError(reply.error)
        self._info = reply.info
        self._windows[int(request.step)] = (int(reply.window.low), int(reply.window.high))
        if self.teacher is None:
            return
        arrays = batch_from_message(reply.batch)
        if int(reply.window.released) < int(reply.window.high) and \
                int(request.first_index) + len(arrays) >= int(reply.window.released):
            self._ask_after = time.monotonic() + LIVE_POLL_S  # the rest is not recorded yet
            self.node.get_logger().info(
                f"waiting for the teacher {self.follows or ''}: {reply.window.released} of {self.total} "
                f"transitions recorded, the window of step {request.step} needs {reply.window.high}",
                throttle_duration_sec=10.0)
        if len(arrays) == 0:
            return
        size = self.teacher.size
        if arrays.first_index < size:  # a copy answered after the data was taken: keep only what is new
            if arrays.first_index + len(arrays) <= size:
                return
            arrays = arrays.take(np.arange(size - arrays.first_index, len(arrays)), size)
        self.checker.check(arrays)  # before it is kept: a bad batch fails the feed and is never sampled
        self.teacher.append(arrays)

    def _spin_until(self, condition, what: str) -> None:
        """Spin until `condition()`, sending the request in flight again while it is unanswered.

        NodeDied when no reply came for `window_timeout_s` and the graph lists no player (a stall
        of this process starts that count anew).
        """
        gone_since, last = None, time.monotonic()
        while True:
            if self._error is not None:
                raise self._error
            if condition():
                return
            if self.stop:
                raise KeyboardInterrupt
            now = time.monotonic()
            if now - last > RETRY_S:
                gone_since = None  # this process did not run: the graph's view of the player may lag
            last = now
            if self._pending is not None and now - self._pending[2] > RETRY_S:
                self._resend()
            self._pump()
            if self.client.service_is_ready():
                gone_since = None
            elif gone_since is None:
                gone_since = now
            elif now - gone_since > self.window_timeout_s and now - self._last_reply > self.window_timeout_s:
                raise NodeDied(f"player stopped: {self.service} is gone, waiting for {what}")
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.node.destroy_client(self.client)
