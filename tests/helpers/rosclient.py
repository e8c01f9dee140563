"""An rclpy client in the test process, for talking to nodes that tests start."""

from __future__ import annotations

import time
from contextlib import contextmanager

import rclpy
from dcur_nodes.common import StopFlag, spin_until


@contextmanager
def ros_client(name: str):
    """An rclpy context and node in this process (ROS_DOMAIN_ID from the env fixture)."""
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node(name, context=context)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        yield node, executor
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)


def call(node, executor, client, request, timeout: float = 20.0):
    if not client.wait_for_service(timeout_sec=timeout):
        raise TimeoutError(f"service {client.srv_name} not available")
    future = client.call_async(request)
    spin_until(node, future.done, StopFlag(), timeout, client.srv_name, executor=executor)
    return future.result()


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
