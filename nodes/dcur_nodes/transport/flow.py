"""Flow control between producers and the logger: what is kept until acknowledged, and the window.

The producer side of the protocol in docs/reliability.md, "Flow control":

* `RetainedPublisher` publishes a stream with sequence numbers, keeps what the logger has
  not acknowledged (at most `capacity`), and publishes it again when the logger asks
  (`logger/resend/<stream>`), when the publisher matches a reader anew, or when it matches a
  reader after publishing to none (a volatile writer delivers nothing to a reader not yet
  discovered, and the last messages of a stream leave no gap behind them to be asked for).
  When acknowledgements stall with messages kept, it sends the newest again (a tail probe):
  a logger that lost the stream's tail sees the gap it leaves and asks for the rest.
* `LoggerWindow` holds the driver (the teacher) back: no step while W transitions or W
  episodes are unacknowledged; `wait_until` waits for a position (a checkpoint, the end).

Acknowledgements reach a node only when its executor runs, so both spin it while they wait.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any

from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from std_msgs.msg import UInt64

from dcur_nodes.common import LATCHED_QOS, LOSSLESS_QOS, StopFlag
from dcur_nodes.transport.integrity import guarded_subscription
from dcur_ros.errors import NodeDied

ACK_TOPICS = {
    "transitions": "logger/recorded",
    "episodes": "logger/episodes_recorded",
    "evaluations": "logger/evaluations_recorded",
}
"""Latched UInt64 counts the logger has on disk (see dcur_nodes.logger)."""
RESEND_TOPICS = {stream: f"logger/resend/{stream}" for stream in ACK_TOPICS}
DEFAULT_WINDOW = 1024
"""Transitions (and episodes) a producer may be ahead of the logger's acknowledgement."""
DEFAULT_CAPACITY = 8192
"""Messages a producer keeps for re-sending at most (oldest first out when full)."""
TAIL_PROBE_S = 2.0
"""Messages kept, and neither an acknowledgement nor a publish for this long: the newest is sent
again. A reader can lose a stream's tail without either side seeing a gap or a rematch: when only
the stopped side expires the other's lease, its reader matches anew on its side alone, and a
volatile reader takes nothing published before. One message per probe keeps the DDS history small."""


def expected_after(stream: str, acknowledged: int) -> int:
    """Return the first sequence number not covered by an acknowledgement of `acknowledged` messages."""
    return acknowledged + 1 if stream == "evaluations" else acknowledged


class RetainedPublisher:
    """A publisher of `stream` whose unacknowledged messages can be sent again."""

    def __init__(self, node: Node, msg_type: Any, topic: str, stream: str,
                 capacity: int = DEFAULT_CAPACITY, intruders: str | None = None) -> None:
        self.node = node
        self.stream = stream
        self.capacity = max(1, int(capacity))
        self.retained: deque[tuple[int, Any]] = deque()
        self.acknowledged = 0
        self.resent = 0
        self.overflowed = False
        self._acks_seen = False
        self._lost_a_reader = False
        self._unheard_from: int | None = None
        """The first message published before any reader was matched (None: none unsent)."""
        self._reader_seen = False
        self.probes = 0
        self._active_at = time.monotonic()
        """When the stream last moved: a publish, a resend or an acknowledgement of more."""
        self.publisher = node.create_publisher(
            msg_type, topic, LOSSLESS_QOS,
            event_callbacks=PublisherEventCallbacks(matched=self._on_matched))
        # Only the run's logger may acknowledge or ask again (an intruder raises out of the spin).
        guarded_subscription(node, UInt64, ACK_TOPICS[stream], self._on_ack, LATCHED_QOS, "logger",
                             policy=intruders)
        guarded_subscription(node, UInt64, RESEND_TOPICS[stream], self._on_resend, LOSSLESS_QOS, "logger",
                             policy=intruders)
        node.create_timer(TAIL_PROBE_S / 4, self._probe_tail)

    def publish(self, number: int, msg: Any) -> None:
        """Publish `msg` (sequence number `number`) and keep it until acknowledged."""
        self.retained.append((int(number), msg))
        if len(self.retained) > self.capacity:
            self.retained.popleft()
            if not self.overflowed:
                self.overflowed = True
                self.node.get_logger().warning(
                    f"{self.stream}: more than {self.capacity} messages unacknowledged (no logger?); the "
                    "oldest can no longer be sent again")
        # Asked only until a first reader is there (not per message of a running stream): a reader
        # lost later is the lease-expiry case of _on_matched.
        if not self._reader_seen:
            if self.publisher.get_subscription_count() > 0:
                self._reader_seen = True
            elif self._unheard_from is None:
                self._unheard_from = int(number)
        self.publisher.publish(msg)
        self._active_at = time.monotonic()

    def get_subscription_count(self) -> int:
        return self.publisher.get_subscription_count()

    def _on_ack(self, msg: UInt64) -> None:
        self._acks_seen = True
        if int(msg.data) > self.acknowledged:
            self._active_at = time.monotonic()
        self.acknowledged = max(self.acknowledged, int(msg.data))
        first = expected_after(self.stream, self.acknowledged)
        while self.retained and self.retained[0][0] < first:
            self.retained.popleft()

    def _on_resend(self, msg: UInt64) -> None:
        self.resend_from(int(msg.data), "the logger asked")

    def _on_matched(self, info: Any) -> None:
        # Only a reader that was lost and found again (a lease expiry) may have missed messages; the
        # first match of a reader (its event may be taken late, after publishing began) has not.
        # Both may be reported at once: then more matches were made than readers added.
        if info.total_count_change - info.current_count_change > 0:
            self._lost_a_reader = True
        if info.total_count_change > 0 and self._unheard_from is not None:
            unheard, self._unheard_from = self._unheard_from, None
            first = max(unheard, expected_after(self.stream, self.acknowledged))
            self.resend_from(first, "published before a reader matched")
        if info.total_count_change > 0 and self._lost_a_reader:
            self._lost_a_reader = False
            if self._acks_seen and self.retained:
                self.resend_from(expected_after(self.stream, self.acknowledged), "a reader matched anew")

    def _probe_tail(self) -> None:
        if not self.retained or time.monotonic() - self._active_at < TAIL_PROBE_S:
            return
        if not self._acks_seen or self._unheard_from is not None:
            return  # no logger yet (a reader that only listens gets no copies); or _on_matched sends it
        if self.publisher.get_subscription_count() == 0:
            return
        self._active_at = time.monotonic()
        self.probes += 1
        self.publisher.publish(self.retained[-1][1])

    def resend_from(self, number: int, why: str) -> None:
        """Publish again every kept message from sequence number `number` on, in order."""
        pending = [(n, m) for n, m in self.retained if n >= number]
        if self.retained and self.retained[0][0] > number:
            self.node.get_logger().error(
                f"{self.stream}: cannot send again from {number}: the oldest message kept is "
                f"{self.retained[0][0]}")
        if not pending:
            return
        self.node.get_logger().warning(f"{self.stream}: sending {len(pending)} message(s) again from "
                                       f"{pending[0][0]} ({why})")
        for _, msg in pending:
            self.publisher.publish(msg)
        self.resent += len(pending)
        self._active_at = time.monotonic()


class LoggerWindow:
    """The driver's view of the logger: acknowledged counts, and waiting for them.

    `sent(transition_done)` counts each step (and each finished episode);
    `before_step()` blocks while `window` transitions or episodes are unacknowledged.
    A wait fails (NodeDied) when the logger acknowledged nothing new for
    `stall_timeout_s` seconds (0: wait for ever).
    """

    def __init__(self, node: Node, spin: Callable[[float], None], stop: StopFlag,
                 window: int = DEFAULT_WINDOW, stall_timeout_s: float = 300.0,
                 intruders: str | None = None) -> None:
        self.node = node
        self.spin = spin
        self.stop = stop
        self.window = max(1, int(window))
        self.stall_timeout_s = float(stall_timeout_s)
        self.acked = dict.fromkeys(ACK_TOPICS, -1)
        self.sent = {"transitions": 0, "episodes": 0}
        self.waited_s = 0.0
        """Seconds spent waiting for the logger (for benchmarks)."""
        self._refresh_at = self.window // 2
        for stream, topic in ACK_TOPICS.items():
            guarded_subscription(node, UInt64, topic, self._make_on_ack(stream), LATCHED_QOS, "logger",
                                 policy=intruders)

    def _make_on_ack(self, stream: str) -> Callable[[UInt64], None]:
        def on_ack(msg: UInt64) -> None:
            self.acked[stream] = max(self.acked[stream], int(msg.data))
        return on_ack

    def start_at(self, transitions: int, episodes: int) -> None:
        """Count from a resumed position (what was produced before counts as sent)."""
        self.sent = {"transitions": int(transitions), "episodes": int(episodes)}

    def count(self, done: bool) -> None:
        """One step was taken (and, if `done`, its episode finished)."""
        self.sent["transitions"] += 1
        if done:
            self.sent["episodes"] += 1

    def _ahead(self) -> int:
        return max(self.sent["transitions"] - self.acked["transitions"],
                   self.sent["episodes"] - self.acked["episodes"])

    def before_step(self, steps: int = 1) -> None:
        """Return once the next `steps` steps (at most `window`) keep the producer within the window."""
        if self._ahead() + steps <= self._refresh_at:
            return
        self.spin(0.0)  # take the latest acknowledgements without waiting
        if self._ahead() + steps > self.window:
            self.wait_until(self.sent["transitions"] - self.window + steps,
                            self.sent["episodes"] - self.window + steps, None, "the window to open")

    def wait_until(self, transitions: int, episodes: int, evaluations: int | None, what: str) -> None:
        """Spin until the logger has acknowledged at least these counts."""
        def reached() -> bool:
            return (self.acked["transitions"] >= transitions and self.acked["episodes"] >= episodes
                    and (evaluations is None or self.acked["evaluations"] >= evaluations))

        started = last_progress = last_report = time.monotonic()
        seen = dict(self.acked)
        while not reached():
            if self.stop:
                raise KeyboardInterrupt
            now = time.monotonic()
            if self.acked != seen:
                seen, last_progress = dict(self.acked), now
            if self.stall_timeout_s > 0 and now - last_progress > self.stall_timeout_s:
                raise NodeDied(self._describe(transitions, episodes, evaluations,
                                              f"nothing new acknowledged for {self.stall_timeout_s:g} s"))
            if now - last_report > 10.0:
                last_report = now
                self.node.get_logger().warning(self._describe(transitions, episodes, evaluations,
                                                              f"waiting {now - started:.0f} s for {what}"))
            self.spin(0.05)
        self.waited_s += time.monotonic() - started

    def _describe(self, transitions: int, episodes: int, evaluations: int | None, why: str) -> str:
        text = (f"logger recorded {max(0, self.acked['transitions'])} of {max(0, transitions)} transitions, "
                f"{max(0, self.acked['episodes'])} of {max(0, episodes)} episodes")
        if evaluations is not None:
            text += f" and {max(0, self.acked['evaluations'])} of {evaluations} evaluations"
        return f"{text} ({why})"


class StallWatch:
    """Notices when this whole process did not run for a while (SIGSTOP, a suspended VM, swapping).

    A daemon thread ticks every `tick_s`; a tick that comes more than `stall_s` late
    marks a stall. After one, the DDS view of every peer may lag for a few seconds (its
    liveliness lease and participant lease ran out while this process slept, and
    discovery has to run again), so peers that look gone may not be: `recently_stalled`
    says whether to give them that time.
    """

    def __init__(self, tick_s: float = 0.25, stall_s: float = 2.0) -> None:
        import threading

        self.tick_s = tick_s
        self.stall_s = stall_s
        self.last_stall: float | None = None
        self.last_stall_s = 0.0
        self.stalls = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="dcur-stall-watch", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self.tick_s):
            now = time.monotonic()
            if now - last > self.stall_s:
                self.last_stall = now
                self.last_stall_s = now - last
                self.stalls += 1
            last = now

    _shared: StallWatch | None = None

    @classmethod
    def shared(cls) -> StallWatch:
        """Return the process's one watch (started on first use)."""
        if cls._shared is None:
            cls._shared = cls()
        return cls._shared

    def recently_stalled(self, within_s: float) -> bool:
        return self.last_stall is not None and time.monotonic() - self.last_stall < within_s

    def close(self) -> None:
        self._stop.set()
