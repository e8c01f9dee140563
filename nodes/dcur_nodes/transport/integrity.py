"""One producer per stream: every stream a node reads is bound to the one publisher it expects.

Any program on the domain can publish on a run's topics, so each subscription the project
reads goes through a `StreamGuard`: the stream is bound, by endpoint GID from the ROS
graph, to the publisher in the node's namespace (the expected node's when several are
there), and a message is used only while the reader is matched with that one writer and no
other publisher is on the topic. Another publisher is an intruder: `intruders: fail` (the
default) raises `IntruderError` naming it, `intruders: warn` drops the stream's messages
while it is there and then asks for a resend (`on_clean`). It does not authenticate anyone;
the rules and their limits: docs/reliability.md, "One producer per stream".
"""

from __future__ import annotations

import time
import weakref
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
"""How long a stream's messages are dropped while the ROS graph lists no publisher of its topic at
all, before that is an intruder: the graph can lag the transport for longer than LIST_WAIT_S (in a
full suite run on 2 cores, a simulator got the logger's acknowledgements before its graph listed
any publisher). Nothing is used meanwhile, and the executor is not held: the graph is looked at
again at each message."""
SERVER_SETTLE_S = 1.0
"""How long a node's first service check watches for a second server being discovered."""
_UNKNOWN = ("_NODE_NAME_UNKNOWN_", "_NODE_NAMESPACE_UNKNOWN_")
PARTICIPANT_BYTES = 12
"""A GID's first bytes, its DDS GUID prefix: the participant, one per process in rclpy."""
_settled_nodes: weakref.WeakSet = weakref.WeakSet()
_bound_producers: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
"""Per reading node, {participant: the producer one of its guards is bound to}."""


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

    `attach(subscription)` once the subscription exists; then `admit()` in its callback:
    True to use the message, False to drop it (warn mode), IntruderError (fail mode).
    """

    def __init__(self, node: Node, topic: str, producer: str, policy: str | None = None,
                 on_clean: Callable[[], None] | None = None, follows: StreamGuard | None = None) -> None:
        self.node = node
        self.follows = follows
        """Another stream of the same producer that binds first: this one is bound only after it, and only
        to a publisher of the same node; messages before that are dropped (they could not be used yet)."""
        self.topic = node.resolve_topic_name(topic)
        self.producer = producer
        self.policy = intruder_policy(node) if policy is None else policy
        self.on_clean = on_clean
        self.bound: Endpoint | None = None
        self.intruders: dict[str, Endpoint] = {}
        self.dropped = 0
        self._subscription: Any = None
        self._checked_at = 0.0
        self._clean = False
        self._unlisted_since: float | None = None
        """When a message first came while the graph listed no publisher (None: not now)."""

    def attach(self, subscription: Any) -> Any:
        self._subscription = subscription
        return subscription

    def admit(self) -> bool:
        """Whether the message just taken may be used (see the class doc)."""
        count = self._subscription.get_publisher_count() if self._subscription is not None else 1
        now = time.monotonic()
        if count <= 1 and self._clean and now - self._checked_at < RECHECK_S:
            return True
        self._checked_at = now
        was_dropping = bool(self.intruders) or self._unlisted_since is not None
        self._clean = self._check(count)
        if self._clean and was_dropping:
            if self.intruders:
                self.node.get_logger().warning(f"{self.topic}: the intruder is gone; {self.dropped} "
                                               "message(s) were dropped while it was there")
            else:
                self.node.get_logger().warning(f"{self.topic}: the ROS graph lists its producer now; "
                                               f"{self.dropped} message(s) were dropped before")
            self.intruders.clear()
            self._unlisted_since = None
            self.dropped = 0
            if self.on_clean is not None:
                self.on_clean()
        if not self._clean:
            self.dropped += 1
        return self._clean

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

    def _settled(self, count: int) -> list[Endpoint]:
        """Return the graph's publishers once it lists `count` of them, all named.

        Or after NAME_WAIT_S while fewer are listed, all named, or none is (at once while the guard
        already waits for the graph to list one); LIST_WAIT_S while one is unnamed. A publisher
        already judged (the bound one, a known intruder) needs no name.
        """
        start = time.monotonic()
        while True:
            endpoints = self._endpoints()
            named = bool(endpoints) and all(e.known or self._judged(e) for e in endpoints)
            if len(endpoints) >= count and named:
                return endpoints
            if not endpoints and self._unlisted_since is not None:
                return endpoints  # still waiting for the graph (UNLISTED_GRACE_S): looked at once a message
            if time.monotonic() - start > (NAME_WAIT_S if named or not endpoints else LIST_WAIT_S):
                return endpoints
            time.sleep(0.05)

    def _judged(self, endpoint: Endpoint) -> bool:
        return endpoint.gid in self.intruders or (self.bound is not None and endpoint.gid == self.bound.gid)

    def _check(self, count: int) -> bool:
        endpoints = self._endpoints()
        only_bound = self.bound is not None and all(e.gid == self.bound.gid for e in endpoints)
        if only_bound and count <= len(endpoints):
            return True  # the usual case, answered without waiting for the graph to name anyone
        endpoints = self._settled(max(count, 1))
        if self.bound is None:
            self.bound = self._choose(endpoints)
            if self.bound is None:
                return False
            self.node.get_logger().info(f"{self.topic}: bound to its producer, {self.bound}")
            _bound_producers.setdefault(self.node, {})[participant_of(self.bound.gid)] = self.bound
        others = [e for e in endpoints if e.gid != self.bound.gid]
        if not others and count > 1:
            others = [Endpoint(*_UNKNOWN, f"unknown; {count} publishers matched, the graph lists "
                               f"{len(endpoints)}")]
        if not others:
            return True
        self._intruders(others)
        return False

    def _choose(self, endpoints: list[Endpoint]) -> Endpoint | None:
        """Pick the producer among the topic's first publishers (None: none may be bound).

        The expected node in this namespace, if it publishes there; else the one publisher in this
        namespace (a stand-in: a robot's driver, a test's node), unless the expected node is up.
        """
        if not endpoints:
            return self._unlisted()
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

    def _unlisted(self) -> None:
        """Drop a message while the graph lists no publisher; after UNLISTED_GRACE_S it is an intruder."""
        now = time.monotonic()
        if self._unlisted_since is None:
            self._unlisted_since = now
            self.node.get_logger().warning(f"{self.topic}: a message came before the ROS graph listed any "
                                           "publisher; dropping the stream's messages until it does")
        elif now - self._unlisted_since > UNLISTED_GRACE_S:
            self._report(f"{self.topic}: messages came for {UNLISTED_GRACE_S:.0f} s from a publisher the ROS "
                         "graph does not list")
            self._unlisted_since = now  # warn mode: said again after as long, not at every message
        return None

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


def guarded_callback(guard: StreamGuard, callback: Callable[..., None],
                     on_error: Callable[[IntruderError], None] | None = None) -> Callable[..., None]:
    """`callback(msg)` for the messages `guard` admits; IntruderError goes to `on_error` if given."""
    def receive(msg: Any) -> None:
        try:
            admitted = guard.admit()
        except IntruderError as exc:
            if on_error is None:
                raise
            on_error(exc)
            return
        if admitted:
            callback(msg)

    return receive


def guarded_subscription(node: Node, msg_type: Any, topic: str, callback: Callable[..., None], qos: Any,
                         producer: str, *, on_error: Callable[[IntruderError], None] | None = None,
                         on_clean: Callable[[], None] | None = None, policy: str | None = None,
                         follows: StreamGuard | None = None, **kwargs: Any) -> tuple[Any, StreamGuard]:
    """`node.create_subscription` whose messages pass a `StreamGuard` bound to `producer`'s publisher.

    Without `on_error`, an intruder (fail mode) raises IntruderError out of the executor's
    spin: the node fails with its one-line error.
    """
    guard = StreamGuard(node, topic, producer, policy=policy, on_clean=on_clean, follows=follows)
    subscription = node.create_subscription(msg_type, topic, guarded_callback(guard, callback, on_error), qos,
                                            **kwargs)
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
