"""One producer per stream: every stream a node reads is bound to the one publisher it expects.

Any program on the domain can publish on a run's topics, so each subscription the project
reads goes through a `StreamGuard`: the stream is bound, by endpoint GID from the ROS
graph, to the publisher in the node's namespace (the expected node's when several are
there), and a message is used only while the reader is matched with that one writer and no
other publisher is on the topic. Another publisher is an intruder: `intruders: fail` (the
default) raises `IntruderError` naming it, `intruders: warn` drops the stream's messages
while it is there and then asks for a resend (`on_clean`). A message that comes before the
graph says who sent it is held until it does. It does not authenticate anyone;
the rules and their limits: docs/reliability.md, "One producer per stream".
"""

from __future__ import annotations

import time
import weakref
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rclpy.node import Node

from dcur_ros.errors import DcurError
from dcur_ros.run import check_intruder_policy

RECHECK_S = 0.5
"""Even with one matched writer, the graph is looked at again after this long (a swap of writers)."""
NAME_WAIT_S = 2.0
"""How long to wait for the graph to name a new publisher (its node's announcement may lag)."""
LIST_WAIT_S = 10.0
"""How long to wait while the graph leaves a publisher of a topic unnamed: under load the ROS graph
can lag the transport by seconds. (While it lists none at all, see UNLISTED_GRACE_S.)"""
UNLISTED_GRACE_S = 60.0
"""How long a stream's messages are held while the ROS graph lists no publisher of its topic at all,
before that is an intruder: the graph can lag the transport for longer than LIST_WAIT_S."""
RETRY_S = 0.05
"""How often a guard that holds messages looks at the graph again."""
HOLD_LIMIT = 10_000
"""The most messages a guard holds while it waits for the graph; older ones are dropped (and, on a
stream with resends, asked for again)."""
SERVER_SETTLE_S = 1.0
"""How long a node's first service check watches for a second server being discovered."""
_UNKNOWN = ("_NODE_NAME_UNKNOWN_", "_NODE_NAMESPACE_UNKNOWN_")
PARTICIPANT_BYTES = 12
"""A GID's first bytes, its DDS GUID prefix: the participant, one per process in rclpy."""
_settled_nodes: weakref.WeakSet = weakref.WeakSet()
_bound_producers: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
"""Per reading node, {participant: the producer one of its guards is bound to}."""

USE, HOLD, DROP = "use", "hold", "drop"
"""A guard's verdicts on a message: use it now; keep it until the graph says who sent it; drop it."""


class IntruderError(DcurError):
    """A publisher other than the stream's own producer sent on it."""


@dataclass(frozen=True)
class Endpoint:
    """A publisher on a topic, as the ROS graph names it."""

    node: str
    namespace: str
    gid: str

    @property
    def known(self) -> bool:
        return self.node not in _UNKNOWN and self.namespace not in _UNKNOWN

    def __str__(self) -> str:
        if not self.known:
            return f"an unnamed node (GID {self.gid})"
        return f"node {self.namespace.rstrip('/')}/{self.node} (namespace {self.namespace}, GID {self.gid})"


def gid_text(gid: Any) -> str:
    return ".".join(f"{int(b):02x}" for b in gid)


def participant_of(gid: str) -> str:
    """Return the participant part of a `gid_text`: the same for every endpoint of one process."""
    return ".".join(gid.split(".")[:PARTICIPANT_BYTES])


def intruder_policy(node: Node) -> str:
    """Return the node's `intruders` parameter (fail when it has none, as a test's own node)."""
    policy = str(node.get_parameter("intruders").value) if node.has_parameter("intruders") else "fail"
    return check_intruder_policy(policy, "parameter intruders")


class StreamGuard:
    """Decides, per message of one subscription, whether it comes from the stream's one producer.

    `attach(subscription)` once the subscription exists; then `receive(msg)` in its callback.
    A message the guard can judge at once is used (`deliver(msg)`) or dropped (warn mode; fail
    mode raises IntruderError, to `on_error` if given). One that comes while the ROS graph does
    not yet say who publishes is held, and a timer looks at the graph again every RETRY_S: once
    it does, the held messages are delivered in order, or dropped. The node's executor is never
    held up. `judge()` is the verdict alone.
    """

    def __init__(self, node: Node, topic: str, producer: str, deliver: Callable[[Any], None] | None = None,
                 *, policy: str | None = None, on_clean: Callable[[], None] | None = None,
                 on_error: Callable[[IntruderError], None] | None = None,
                 follows: StreamGuard | None = None) -> None:
        self.node = node
        self.follows = follows
        """Another stream of the same producer that binds first: this one is bound only after it, and only
        to a publisher of the same node; messages before that are held."""
        self.topic = node.resolve_topic_name(topic)
        self.producer = producer
        self.policy = intruder_policy(node) if policy is None else policy
        self.deliver = deliver
        self.on_clean = on_clean
        """Called once the stream is clean again after messages were dropped (to ask for them again)."""
        self.on_error = on_error
        self.bound: Endpoint | None = None
        self.intruders: dict[str, Endpoint] = {}
        self.dropped = 0
        self.held: deque[Any] = deque()
        self._subscription: Any = None
        self._checked_at = 0.0
        self._clean = False
        self._wait: tuple[Any, float] | None = None
        """(the graph's state, since when) while waiting for the graph to name or list publishers."""
        self._retry_timer: Any = None
        self._held_since = 0.0

    def attach(self, subscription: Any) -> Any:
        self._subscription = subscription
        return subscription

    def receive(self, msg: Any) -> None:
        """Use, hold or drop one message of the stream (see the class doc)."""
        verdict = self._judge_or_fail()
        if verdict == USE:
            self._release()
            self._deliver(msg)
        elif verdict == HOLD:
            self._hold(msg)
        else:
            self._drop_held()
            if verdict == DROP:
                self.dropped += 1

    def judge(self) -> str:
        """Return USE, HOLD or DROP for a message taken now; fail mode raises IntruderError."""
        count = self._subscription.get_publisher_count() if self._subscription is not None else 1
        now = time.monotonic()
        if count <= 1 and self._clean and now - self._checked_at < RECHECK_S:
            return USE
        self._checked_at = now
        verdict = self._check(count, now)
        self._clean = verdict == USE
        if self._clean and (self.intruders or self.dropped):
            why = "the intruder is gone" if self.intruders else "the ROS graph lists its producer now"
            self.node.get_logger().warning(f"{self.topic}: {why}; {self.dropped} message(s) were dropped "
                                           "before")
            self.intruders.clear()
            self.dropped = 0
            if self.on_clean is not None:
                self.on_clean()
        return verdict

    def _judge_or_fail(self) -> str | None:
        try:
            return self.judge()
        except IntruderError as exc:
            self._drop_held()
            self.dropped += 1
            if self.on_error is None:
                raise
            self.on_error(exc)
            return None

    def _deliver(self, msg: Any) -> None:
        if self.deliver is not None:
            self.deliver(msg)

    def _hold(self, msg: Any) -> None:
        if not self.held:
            self._held_since = time.monotonic()
        self.held.append(msg)
        if len(self.held) > HOLD_LIMIT:
            self.held.popleft()
            self.dropped += 1
        if self._retry_timer is None:
            self._retry_timer = self.node.create_timer(RETRY_S, self._retry)
        elif self._retry_timer.is_canceled():
            self._retry_timer.reset()

    def _retry(self) -> None:
        if not self.held:
            self._retry_timer.cancel()
            return
        verdict = self._judge_or_fail()
        if verdict == USE:
            self._release()
        elif verdict != HOLD:
            self._drop_held()

    def _release(self) -> None:
        held_s = time.monotonic() - self._held_since
        if self.held and held_s > NAME_WAIT_S:
            self.node.get_logger().info(f"{self.topic}: {len(self.held)} message(s) held for {held_s:.1f} s, "
                                        "until the ROS graph listed their publisher, are used now")
        while self.held:
            self._deliver(self.held.popleft())
        if self._retry_timer is not None:
            self._retry_timer.cancel()

    def _drop_held(self) -> None:
        self.dropped += len(self.held)
        self.held.clear()
        if self._retry_timer is not None:
            self._retry_timer.cancel()

    def _endpoints(self) -> list[Endpoint]:
        """Return the topic's publishers, naming an unnamed one after its process's bound producer.

        After a lease expiry the graph can list a process's endpoints again before it names their
        nodes, for longer than LIST_WAIT_S under load; a producer's process is the one this node's
        guards bound while the graph named it.
        """
        producers = _bound_producers.get(self.node, {})
        endpoints = []
        for info in self.node.get_publishers_info_by_topic(self.topic):
            endpoint = Endpoint(info.node_name, info.node_namespace, gid_text(info.endpoint_gid))
            producer = producers.get(participant_of(endpoint.gid))
            if not endpoint.known and producer is not None:
                endpoint = Endpoint(producer.node, producer.namespace, endpoint.gid)
            endpoints.append(endpoint)
        return endpoints

    def _waiting(self, endpoints: list[Endpoint], count: int, now: float) -> bool:
        """Whether to wait for the graph to list `count` publishers, all named (a judged one needs no name).

        It is waited for at most NAME_WAIT_S while fewer are listed, all named; LIST_WAIT_S while
        one is unnamed; UNLISTED_GRACE_S while none is and the stream is not bound yet. Each new
        state of the graph starts its own wait.
        """
        named = all(e.known or self._judged(e) for e in endpoints)
        if endpoints and len(endpoints) >= count and named:
            self._wait = None
            return False
        if not endpoints and self.bound is None:
            limit = UNLISTED_GRACE_S
        else:
            limit = NAME_WAIT_S if named else LIST_WAIT_S
        state = (count, tuple(e.gid for e in endpoints))
        if self._wait is None or self._wait[0] != state:
            self._wait = (state, now)
        return now - self._wait[1] < limit

    def _judged(self, endpoint: Endpoint) -> bool:
        return endpoint.gid in self.intruders or (self.bound is not None and endpoint.gid == self.bound.gid)

    def _check(self, count: int, now: float) -> str:
        endpoints = self._endpoints()
        only_bound = self.bound is not None and all(e.gid == self.bound.gid for e in endpoints)
        if only_bound and count <= len(endpoints):
            return USE  # the usual case, answered without waiting for the graph to name anyone
        if self._waiting(endpoints, max(count, 1), now):
            return DROP if self.intruders else HOLD
        if self.bound is None:
            if not endpoints:
                self._wait = None  # warn mode: said again after as long, not at every message
                self._report(f"{self.topic}: messages came for {UNLISTED_GRACE_S:.0f} s from a publisher the "
                             "ROS graph does not list")
                return DROP
            chosen = self._choose(endpoints)
            if chosen is None:
                return DROP if self.intruders else HOLD
            self.bound = chosen
            self.node.get_logger().info(f"{self.topic}: bound to its producer, {self.bound}")
            _bound_producers.setdefault(self.node, {})[participant_of(self.bound.gid)] = self.bound
        others = [e for e in endpoints if e.gid != self.bound.gid]
        if not others and count > 1:
            others = [Endpoint(*_UNKNOWN, f"unknown; {count} publishers matched, the graph lists "
                               f"{len(endpoints)}")]
        if not others:
            return USE
        self._intruders(others)
        return DROP

    def _choose(self, endpoints: list[Endpoint]) -> Endpoint | None:
        """Pick the producer among the topic's first publishers (None: none may be bound yet).

        The expected node in this namespace, if it publishes there; else the one publisher in this
        namespace (a stand-in: a robot's driver, a test's node), unless the expected node is up.
        """
        own = self.node.get_namespace()
        local = [e for e in endpoints if e.namespace == own]
        expected = [e for e in local if e.node == self.producer]
        if self.follows is not None:
            first = self.follows.bound
            if first is None:
                return None
            expected = [e for e in endpoints if (e.node, e.namespace) == (first.node, first.namespace)]
            if len(expected) != 1:
                self._intruders(endpoints, why=f"the stream's producer is {first.namespace.rstrip('/')}/"
                                               f"{first.node}, which publishes {self.follows.topic}")
                return None
        if len(expected) == 1:
            chosen = expected[0]
        elif not expected and len(local) == 1 and (self.producer, own) not in self._nodes():
            chosen = local[0]
        else:
            self._intruders(endpoints, why=f"the stream's producer is the one {self.producer} node in {own}")
            return None
        others = [e for e in endpoints if e is not chosen]
        if others:
            self.bound = chosen  # so that the report names it
            self._intruders(others)
        return chosen

    def _nodes(self) -> list[tuple[str, str]]:
        return self.node.get_node_names_and_namespaces()

    def _intruders(self, endpoints: list[Endpoint], why: str = "") -> None:
        new = [e for e in endpoints if e.gid not in self.intruders]
        for endpoint in new:
            self.intruders[endpoint.gid] = endpoint
        if not new and self.policy == "warn":
            return
        expected = f"its producer is {self.bound}" if self.bound is not None else why
        names = "; ".join(str(e) for e in (new or endpoints))
        self._report(f"intruder on {self.topic}: {names} publishes there, but {expected}")

    def _report(self, text: str) -> None:
        if self.policy == "fail":
            raise IntruderError(f"{text} (nothing it sent is used; intruders:=warn drops and warns instead)")
        self.node.get_logger().warning(f"{text}; dropping the stream's messages while it is there")


def guarded_subscription(node: Node, msg_type: Any, topic: str, callback: Callable[..., None], qos: Any,
                         producer: str, *, on_error: Callable[[IntruderError], None] | None = None,
                         on_clean: Callable[[], None] | None = None, policy: str | None = None,
                         follows: StreamGuard | None = None, **kwargs: Any) -> tuple[Any, StreamGuard]:
    """`node.create_subscription` whose messages pass a `StreamGuard` bound to `producer`'s publisher.

    Without `on_error`, an intruder (fail mode) raises IntruderError out of the executor's
    spin: the node fails with its one-line error.
    """
    guard = StreamGuard(node, topic, producer, callback, policy=policy, on_clean=on_clean, on_error=on_error,
                        follows=follows)
    subscription = node.create_subscription(msg_type, topic, guard.receive, qos, **kwargs)
    guard.attach(subscription)
    return subscription, guard


def servers_of(node: Node, service: str) -> list[str]:
    """Return the nodes (namespace/name) the graph lists as servers of `service` (in `node`'s namespace)."""
    resolved = node.resolve_service_name(service)
    found = []
    for name, namespace in node.get_node_names_and_namespaces():
        try:
            services = node.get_service_names_and_types_by_node(name, namespace)
        except Exception:  # the node left between the two calls: it serves nothing now
            continue
        if any(served == resolved for served, _ in services):
            found.append(f"{namespace.rstrip('/')}/{name}")
    return found


def require_one_server(node: Node, service: str, what: str) -> None:
    """Raise IntruderError when more than one server offers `service`: whose answer a client gets is unknown.

    `wait_for_service` returns once one server is seen; a second one's endpoints may be discovered
    a moment later. So the first check of each node watches the count for SERVER_SETTLE_S.
    """
    resolved = node.resolve_service_name(service)
    settle_until = time.monotonic() + (0.0 if node in _settled_nodes else SERVER_SETTLE_S)
    _settled_nodes.add(node)
    count = node.count_services(resolved)
    while count <= 1 and time.monotonic() < settle_until:
        time.sleep(0.05)
        count = node.count_services(resolved)
    if count <= 1:
        return
    deadline = time.monotonic() + NAME_WAIT_S
    names = servers_of(node, service)
    while len(names) < count and time.monotonic() < deadline:  # the nodes' names may lag their endpoints
        time.sleep(0.05)
        names = servers_of(node, service)
    listed = ", ".join(names) if names else "nodes the ROS graph does not name yet"
    raise IntruderError(f"{what}: {count} servers of {resolved} ({listed}); a namespace must have exactly "
                        "one, so this client does not start")
