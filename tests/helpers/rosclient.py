"""An rclpy client in the test process, for talking to nodes that tests start."""

from __future__ import annotations

import time
from contextlib import contextmanager

import rclpy
from dcur_nodes.common import StopFlag, spin_until
from rclpy.parameter import Parameter

from dcur_ros.errors import NodeDied


@contextmanager
def ros_client(name: str, token: str = ""):
    """An rclpy context and node in this process (ROS_DOMAIN_ID from the env fixture).

    With `token`, the node has the `run_token` parameter, as a run's own node has.
    """
    context = rclpy.Context()
    rclpy.init(context=context)
    overrides = [Parameter("run_token", value=token)] if token else []
    node = rclpy.create_node(name, context=context, parameter_overrides=overrides,
                             automatically_declare_parameters_from_overrides=True)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)


def call(node, executor, client, request, timeout: float = 20.0, resend_every: float | None = None):
    """The answer to `request`, within `timeout` s.

    `resend_every` (for an idempotent request only): send it again whenever no answer came
    for that long. A client's first request can be answered before the server has discovered
    the client's reply reader, and that answer is lost; under load the window is seconds wide.
    """
    if not client.wait_for_service(timeout_sec=timeout):
        raise TimeoutError(f"service {client.srv_name} not available")
    deadline = time.monotonic() + timeout
    futures = [client.call_async(request)]

    def answered() -> bool:
        return any(future.done() for future in futures)

    while True:
        left = deadline - time.monotonic()
        try:
            wait = max(min(left, resend_every or left), 0.01)
            spin_until(node, answered, StopFlag(), wait, client.srv_name, executor=executor)
            return next(future for future in futures if future.done()).result()
        except NodeDied:
            if resend_every is None or time.monotonic() >= deadline:
                raise
            futures.append(client.call_async(request))


def wait_for(predicate, timeout: float, what: str, poll: float = 0.05) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(what)
        time.sleep(poll)


def spin_for(executor, seconds: float) -> None:
    """Spin `executor` for `seconds`: lets anything still in flight arrive before a "nothing more" check."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
