"""Waiting on a service client or a node's services without `executor.spin_once` per call.

Each `spin_once` rebuilds a wait set over every entity of every node of the executor,
which was most of a round trip's cost for a simulator answering one small request per
step. The fast path uses rclpy's private C extension directly: `ResponseWaiter.wait` waits
on a wait set of only its client, `serve_services` on one of only the node's services and
runs `after_response()` once each response is sent. The public path does the same with
`executor.spin_once`. Which path runs is decided once per process (`fast_path_status`):
the fast path only on rclpy versions in `KNOWN_GOOD_VERSIONS` whose private API has the
expected shape (`private_api_problem`); `DCUR_RCLPY_FAST_PATH=0` forces the public path,
`1` the fast path (`FastPathUnavailable` if it cannot). Details: docs/ROS.md, "The service
fast path".
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import os
import re
import time
from collections.abc import Callable

import rclpy
import rclpy.client
import rclpy.executors
import rclpy.service
import rclpy.utilities
from rclpy.node import Node

from dcur_ros.errors import NodeDied, one_line

ENV_VAR = "DCUR_RCLPY_FAST_PATH"
RCLPY_DISTRIBUTIONS = ("rclpy", "ros-jazzy-rclpy")
"""The names rclpy may be installed under (PyPI wheels); the first one found is used."""
KNOWN_GOOD_VERSIONS = ((7, 0), (8, 0))
"""rclpy versions the fast path is known to work with: at least the first, below the second
(ROS 2 Jazzy is rclpy 7.x)."""

WAIT_SLICE_NS = 10_000_000
"""How long one wait for a response lasts before the stop flag and deadline are checked."""
PUBLIC_SLICE_S = 0.1
"""The longest one `executor.spin_once` lasts on the public path before the same checks."""
IDLE_WAIT_NS = 100_000_000
"""How long `serve_services` waits for a request before it checks the stop flag and spins
the executor."""
SPIN_EVERY = 500
"""`serve_services` also runs the rest of the node's callbacks every this many requests ..."""
SPIN_EVERY_S = 0.02
"""... and at least this often while requests keep coming (acknowledgements, resend requests and
timers must not wait behind a client that steps as fast as it can)."""
DRAIN_LIMIT = 1000
"""The most callbacks one `run_ready_callbacks` runs before requests are served again."""

_SIGNATURES = {
    # (object, method): number of parameters, self included, in pybind11's signature line;
    # WaitSet(subscriptions, guard conditions, timers, clients, services, events, context)
    ("WaitSet", "__init__"): 8,
    ("WaitSet", "clear_entities"): 1,
    ("WaitSet", "add_client"): 2,
    ("WaitSet", "add_service"): 2,
    ("WaitSet", "wait"): 2,
    ("WaitSet", "is_ready"): 3,
    ("Client", "take_response"): 2,
    ("Service", "service_take_request"): 2,
}
_PYTHON_METHODS = (
    (rclpy.client.Client, "get_pending_request"),
    (rclpy.client.Client, "service_is_ready"),
    (rclpy.service.Service, "send_response"),
)


class FastPathUnavailable(RuntimeError):
    """`DCUR_RCLPY_FAST_PATH=1` asked for the fast path, but this rclpy does not offer it."""


def rclpy_version() -> str | None:
    """Return the installed rclpy distribution's version, or None when no distribution is found."""
    for name in RCLPY_DISTRIBUTIONS:
        with contextlib.suppress(importlib.metadata.PackageNotFoundError):
            return importlib.metadata.version(name)
    return None


def version_problem(version: str | None) -> str | None:
    """Why `version` is not known to work with the fast path, or None if it is."""
    low, high = KNOWN_GOOD_VERSIONS
    known = f">= {'.'.join(map(str, low))}, < {'.'.join(map(str, high))}"
    if version is None:
        return f"no rclpy distribution ({', '.join(RCLPY_DISTRIBUTIONS)}) found to read a version from"
    match = re.match(r"(\d+)(?:\.(\d+))?", version)
    if match is None:
        return f"rclpy version {version!r} is not understood (known to work: {known})"
    parsed = (int(match.group(1)), int(match.group(2) or 0))
    if not low <= parsed < high:
        return f"rclpy {version} is outside the versions known to work ({known})"
    return None


def _parameter_count(function: object) -> int | None:
    """Count the parameters in a pybind11 function's signature line; None if it has none."""
    doc = getattr(function, "__doc__", None) or ""
    first = doc.strip().splitlines()[0] if doc.strip() else ""
    match = re.match(r"^\w+\((.*)\)\s*->", first)
    if match is None:
        return None
    inside, depth, count = match.group(1), 0, 1
    if not inside.strip():
        return 0
    for char in inside:
        if char in "[(":
            depth += 1
        elif char in "])":
            depth -= 1
        elif char == "," and depth == 0:
            count += 1
    return count


def private_api_problem(context: rclpy.context.Context | None = None) -> str | None:
    """Why rclpy's private extension cannot be used as this module uses it, or None.

    Checks that the extension and its `WaitSet`, `Client.take_response` and
    `Service.service_take_request` exist with the parameter counts used here, that the
    Python-level methods used exist, and, given an initialised `context`, that a wait
    set of the same arity can be built and queried.
    """
    try:
        from rclpy.impl.implementation_singleton import rclpy_implementation as impl
    except Exception as exc:  # any failure means: do not use it
        return f"rclpy's C extension is not importable: {exc}"
    for (owner, method), expected in _SIGNATURES.items():
        cls = getattr(impl, owner, None)
        function = getattr(cls, method, None) if cls is not None else None
        if function is None:
            return f"rclpy's C extension has no {owner}.{method}"
        count = _parameter_count(function)
        if count != expected:
            return (f"rclpy's {owner}.{method} takes {count if count is not None else 'unknown'} "
                    f"parameters, not {expected}")
    for cls, method in _PYTHON_METHODS:
        if not callable(getattr(cls, method, None)):
            return f"rclpy's {cls.__name__} has no {method}"
    if context is not None:
        try:
            with context.handle:
                wait_set = impl.WaitSet(0, 0, 0, 1, 1, 0, context.handle)
                wait_set.clear_entities()
                ready = (wait_set.is_ready("client", 0), wait_set.is_ready("service", 0))
        except Exception as exc:
            return f"rclpy's WaitSet does not work as expected: {one_line(exc)}"
        if ready != (False, False):
            return f"rclpy's WaitSet.is_ready answered {ready} on an empty wait set"
    return None


def capability_problem(version: str | None = None,
                       context: rclpy.context.Context | None = None) -> str | None:
    """Why the fast path is not usable here (`version` defaults to the installed one), or None."""
    return version_problem(rclpy_version() if version is None else version) or private_api_problem(context)


_status: tuple[bool, str] | None = None


def fast_path_status(context: rclpy.context.Context | None = None) -> tuple[bool, str]:
    """(whether the fast path is used, why), decided once per process.

    The first call needs an initialised rclpy `context` (default: rclpy's default
    context) unless `DCUR_RCLPY_FAST_PATH=0`. Raises `FastPathUnavailable` when the
    variable is 1 and the check fails, ValueError when it has another value.
    """
    global _status
    if _status is not None:
        return _status
    setting = os.environ.get(ENV_VAR, "").strip().lower()
    if setting not in ("", "auto", "0", "1"):
        raise ValueError(f"{ENV_VAR}={setting!r}: use 0 (public API), 1 (fast path) or leave it unset")
    if setting == "0":
        _status = (False, f"{ENV_VAR}=0")
        return _status
    if context is None:
        context = rclpy.utilities.get_default_context()
    if not context.ok():
        raise RuntimeError("the rclpy wait path can only be chosen after rclpy.init "
                           "(context not initialised)")
    problem = capability_problem(context=context)
    if problem is not None and setting == "1":
        raise FastPathUnavailable(f"{ENV_VAR}=1 but the fast path is unavailable: {problem}")
    if problem is not None:
        _status = (False, problem)
    else:
        _status = (True, f"{ENV_VAR}=1" if setting == "1" else f"rclpy {rclpy_version()}")
    return _status


def fast_path_enabled(context: rclpy.context.Context | None = None) -> bool:
    """Whether this process uses the private fast path (see `fast_path_status`)."""
    return fast_path_status(context)[0]


def describe_path(context: rclpy.context.Context | None = None) -> str:
    """One line naming the path in use and why, for a node's start-up log."""
    enabled, why = fast_path_status(context)
    if enabled:
        return f"rclpy wait path: fast (private wait set; {why})"
    return f"rclpy wait path: public (executor; {why})"


def _private():
    from rclpy.impl.implementation_singleton import rclpy_implementation as impl

    return impl


class ResponseWaiter:
    """Waits for service clients' responses; one per caller, it keeps a wait set per client."""

    def __init__(self, node: Node, executor: rclpy.executors.Executor) -> None:
        self.node = node
        self.executor = executor
        self.fast = fast_path_enabled(node.context)
        self._wait_sets: dict = {}

    def wait(self, client: rclpy.client.Client, future: rclpy.task.Future, stop,
             timeout_s: float, name: str) -> None:
        """Return once `future` (a request of `client`) is done.

        Raises KeyboardInterrupt when `stop` is set, NodeDied when no answer came in
        `timeout_s` (naming `name`, the peer) or the service is gone.
        """
        if self.fast:
            self._wait_fast(client, future, stop, timeout_s, name)
        else:
            self._wait_public(client, future, stop, timeout_s, name)

    @staticmethod
    def _give_up(client, timeout_s: float, name: str) -> NodeDied:
        if not client.service_is_ready():
            return NodeDied(f"{name} stopped: {client.srv_name} is gone")
        return NodeDied(f"{name}: no answer from {client.srv_name} in {timeout_s:.0f} s")

    def _wait_public(self, client, future, stop, timeout_s: float, name: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not future.done():
            if stop:
                raise KeyboardInterrupt
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise self._give_up(client, timeout_s, name)
            if not self.executor.context.ok():
                raise NodeDied(f"{name}: the ROS context was shut down while waiting for {client.srv_name}")
            self.executor.spin_once(timeout_sec=min(PUBLIC_SLICE_S, remaining))

    def _wait_fast(self, client, future, stop, timeout_s: float, name: str) -> None:
        impl = _private()
        context_handle = self.node.context.handle
        wait_set = self._wait_sets.get(client)
        if wait_set is None:
            wait_set = impl.WaitSet(0, 0, 0, 1, 0, 0, context_handle)
            self._wait_sets[client] = wait_set
        handle = client.handle
        response_type = client.srv_type.Response
        deadline = time.monotonic() + timeout_s
        while not future.done():
            if stop:
                raise KeyboardInterrupt
            with context_handle, handle:
                wait_set.clear_entities()
                wait_set.add_client(handle)
                wait_set.wait(WAIT_SLICE_NS)
                header, response = (handle.take_response(response_type)
                                    if wait_set.is_ready("client", 0) else (None, None))
            if header is not None:
                try:
                    answered = client.get_pending_request(header.request_id.sequence_number)
                except KeyError:
                    pass  # an answer to a request that was given up
                else:
                    answered.set_result(response)
            elif time.monotonic() > deadline:
                raise self._give_up(client, timeout_s, name)


def run_ready_callbacks(executor: rclpy.executors.Executor, limit: int = DRAIN_LIMIT) -> int:
    """Run every callback that is ready now (at most `limit`), without waiting; return how many ran.

    One `executor.spin_once(timeout_sec=0)` runs one callback, and one wait of the executor
    makes each ready entity run once (one message of each subscription). A node that spins once
    per slice of other work falls behind whenever more is ready; this waits again, without a
    timeout, until a wait finds nothing ready.
    """
    ran = 0
    while ran < limit:
        ran_in_this_wait = 0
        while ran < limit:
            try:
                handler, _entity, _node = executor.wait_for_ready_callbacks(timeout_sec=0)
            except rclpy.executors.TimeoutException:  # this wait's ready entities have all run
                break
            except (rclpy.executors.ShutdownException, rclpy.executors.ConditionReachedException):
                return ran
            handler()
            if handler.exception() is not None:
                raise handler.exception()
            ran += 1
            ran_in_this_wait += 1
        if ran_in_this_wait == 0:
            break
    return ran


def serve_services(node: Node, executor: rclpy.executors.Executor, stop,
                   after_response: Callable[[], None] = lambda: None) -> None:
    """Answer `node`'s service requests, as the executor would, until `stop` is set.

    `after_response()` runs after each response has been sent (and after each time the
    executor ran), so work it does, such as publishing, is off the caller's round trip.
    Logs the path in use once at start.
    """
    node.get_logger().info(describe_path(node.context))
    if fast_path_enabled(node.context):
        _serve_fast(node, executor, stop, after_response)
    else:
        timeout_s = IDLE_WAIT_NS / 1e9
        while not stop:
            executor.spin_once(timeout_sec=timeout_s)
            after_response()


def _serve_fast(node: Node, executor, stop, after_response: Callable[[], None]) -> None:
    impl = _private()
    context_handle = node.context.handle
    services: tuple = ()
    wait_set = None
    served = 0
    spun_at = time.monotonic()
    while not stop:
        current = tuple(node.services)
        if wait_set is None or current != services:
            services = current
            wait_set = impl.WaitSet(0, 0, 0, 0, len(services), 0, context_handle)
        taken = []
        with context_handle:
            wait_set.clear_entities()
            for service in services:
                wait_set.add_service(service.handle)
            wait_set.wait(IDLE_WAIT_NS)
            for i, service in enumerate(services):
                if wait_set.is_ready("service", i):
                    with service.handle:
                        request, header = service.handle.service_take_request(service.srv_type.Request)
                    if header is not None:
                        taken.append((service, request, header))
        for service, request, header in taken:
            service.send_response(service.callback(request, service.srv_type.Response()), header)
            after_response()
        served += len(taken)
        now = time.monotonic()
        if not taken or served >= SPIN_EVERY or now - spun_at >= SPIN_EVERY_S:
            served, spun_at = 0, now
            run_ready_callbacks(executor)
            after_response()
