"""Request and reply between a run's nodes: sent again until answered, refused without the run's token.

Every exchange that must lose nothing is a ROS service call. The reply is the
acknowledgement, so a client only has to send the same request again when no reply came
(`call`), and a server only has to answer a request it has seen before from what it has
(`ReplyCache`, or an idempotent handler such as the logger's counts). Each request carries
the run's token, which the launcher draws for every run (`run_token`); a server refuses a
request without it (`TokenCheck`), and a client refuses a reply without it. What the token
does and does not guard against: docs/reliability.md, "Who may write into a run".
"""

from __future__ import annotations

import os
import time
import weakref
from typing import Any

import rclpy
from rclpy.node import Node

from dcur_ros.errors import DcurError, NodeDied
from dcur_ros.run import check_intruder_policy

RETRY_S = 2.0
"""A request unanswered for this long is sent again, unchanged (its request or its reply was lost)."""
SERVICE_WAIT_S = 60.0
"""How long a client waits for its server to appear before it gives up."""
WAIT_REPORT_S = 10.0
"""A client that waits longer than this for a reply says so in its log."""
SERVER_SETTLE_S = 1.0
"""How long a client's first check watches for a second server of its service being discovered."""


class IntruderError(DcurError):
    """A request or reply without the run's token."""


def run_token(node: Node) -> str:
    """Return the node's `run_token` parameter ('' when it has none: a node started on its own)."""
    return str(node.get_parameter("run_token").value) if node.has_parameter("run_token") else ""


def intruder_policy(node: Node) -> str:
    """Return the node's `intruders` parameter (fail when it has none, as a test's own node)."""
    policy = str(node.get_parameter("intruders").value) if node.has_parameter("intruders") else "fail"
    return check_intruder_policy(policy, "parameter intruders")


def producer_name(node: Node) -> str:
    """Return who sends: the node's full name and its process (a restarted node is a new producer)."""
    return f"{node.get_fully_qualified_name()}#{os.getpid()}"


class TokenCheck:
    """A server's door: `admits(request, service)` is False for a request without the run's token.

    A node without a token (started on its own, not by a run's launcher) admits every request.

    With `intruders: fail` the first refusal sets `error` (one line naming the service and the
    sender), which the node's loop raises; with `warn` the request is refused and logged.
    """

    def __init__(self, node: Node) -> None:
        self.node = node
        self.token = run_token(node)
        self.policy = intruder_policy(node)
        self.error: str | None = None
        self.refused = 0

    def admits(self, request: Any, service: str) -> bool:
        if not self.token or request.token == self.token:  # a node started on its own takes any request
            return True
        self.refused += 1
        sender = request.producer if hasattr(request, "producer") else getattr(request, "consumer", "")
        text = (f"intruder on {self.node.resolve_service_name(service)}: a request from "
                f"{sender or 'an unnamed sender'} without the run's token")
        if self.policy == "fail":
            self.error = self.error or text
        else:
            self.node.get_logger().warning(f"{text}; refused ({self.refused} so far)",
                                           throttle_duration_sec=1.0)
        return False

    def raise_error(self) -> None:
        if self.error is not None:
            raise IntruderError(self.error)


class ReplyCache:
    """The last reply of each (service, producer): a numbered request sent again is answered from it.

    A request with `sequence` 0 is not numbered and always taken (a plain client of its own).
    """

    def __init__(self) -> None:
        self._last: dict[tuple[str, str], tuple[int, Any]] = {}

    def answer(self, service: str, request: Any, response: Any, handler) -> Any:
        number = int(request.sequence)
        if number == 0:
            return handler(request, response)
        key = (service, request.producer)
        last = self._last.get(key)
        if last is not None and last[0] == number:
            return last[1]
        answer = handler(request, response)
        self._last[key] = (number, answer)
        return answer


def call(node: Node, client: Any, request: Any, executor: rclpy.executors.Executor, stop: Any,
         timeout_s: float, name: str, token: str | None = None, policy: str = "fail",
         sent: Any = None) -> Any:
    """Send `request` on `client` (or wait for `sent`, its future) until a reply comes; return it.

    Unanswered for RETRY_S, the same request is sent again; the first reply to any of the
    copies is taken. With a `token` (not empty), a reply without it is an intruder's: IntruderError in fail
    mode, waited past in warn mode. NodeDied after `timeout_s` without a reply (0: never),
    KeyboardInterrupt when `stop` is set. A wait longer than WAIT_REPORT_S is logged.
    """
    started = time.monotonic()
    deadline = None if timeout_s <= 0 else started + timeout_s
    futures = [] if sent is None else [sent]
    retry_at = started if sent is None else started + RETRY_S
    reported = started
    try:
        while True:
            now = time.monotonic()
            if now >= retry_at:
                futures.append(client.call_async(request))
                retry_at = now + RETRY_S
            for future in [f for f in futures if f.done()]:
                answer = future.result()
                if answer is None:
                    raise NodeDied(f"{name}: {client.srv_name} failed: {future.exception()}")
                if not token or answer.token == token:
                    return answer
                futures.remove(future)
                text = f"intruder on {client.srv_name}: a reply without the run's token (a second server?)"
                if policy == "fail":
                    raise IntruderError(text)
                node.get_logger().warning(f"{text}; ignored", throttle_duration_sec=1.0)
            if stop:
                raise KeyboardInterrupt
            if deadline is not None and now > deadline:
                what = "is gone" if not client.service_is_ready() else f"did not answer in {timeout_s:.0f} s"
                raise NodeDied(f"{name}: {client.srv_name} {what}")
            if now - reported > WAIT_REPORT_S:
                reported = now
                node.get_logger().warning(f"waiting {now - started:.0f} s for {client.srv_name} to answer "
                                          f"({len(futures)} tries)")
            executor.spin_once(timeout_sec=0.05)
    finally:
        for future in futures:
            if not future.done():
                client.remove_pending_request(future)


def servers_of(node: Node, resolved: str) -> list[str]:
    """Return the nodes (namespace/name) the graph lists as servers of the service `resolved`."""
    found = []
    for name, namespace in node.get_node_names_and_namespaces():
        try:
            services = node.get_service_names_and_types_by_node(name, namespace)
        except Exception:  # the node left between the two calls: it serves nothing now
            continue
        if any(served == resolved for served, _ in services):
            found.append(f"{namespace.rstrip('/')}/{name}")
    return found


def require_one_server(node: Node, service: str, who: str) -> None:
    """Raise IntruderError when two servers offer `service`: whose answer a client gets would be unknown.

    A simulator's replies carry no token (a robot's driver knows none), so its clients count its
    servers instead. `wait_for_service` returns once one server is seen and a second one can be
    discovered a moment later, so the first check of each node watches for SERVER_SETTLE_S.
    """
    resolved = node.resolve_service_name(service)
    settle_until = time.monotonic() + (0.0 if node in _settled else SERVER_SETTLE_S)
    _settled.add(node)
    count = node.count_services(resolved)
    while count <= 1 and time.monotonic() < settle_until:
        time.sleep(0.05)
        count = node.count_services(resolved)
    if count <= 1:
        return
    deadline = time.monotonic() + SERVER_SETTLE_S
    names = servers_of(node, resolved)
    while len(names) < count and time.monotonic() < deadline:  # the nodes' names may lag their endpoints
        time.sleep(0.05)
        names = servers_of(node, resolved)
    listed = ", ".join(names) if names else "nodes the ROS graph does not name yet"
    raise IntruderError(f"{who}: {count} servers of {resolved} ({listed}); a namespace must have exactly "
                        "one, so this client does not start")


_settled: weakref.WeakSet = weakref.WeakSet()
