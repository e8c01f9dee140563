"""A small driver: N random actions through a simulator node's step service.

It saves every transition it received (npz), so a test can compare them with the bag.
It waits until the simulator's transitions publisher has matched a subscriber (the
logger) before it starts, so no transition is published to nobody.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import rclpy
from dcur_interfaces.srv import DescribeEnv, ResetEnv, StepEnv
from dcur_nodes.common import init_ros, shutdown_ros, spin_until, transition_from_msg

from dcur_ros.transitions import TransitionArrays


def call(node, client, request, stop, what):
    future = client.call_async(request)
    spin_until(node, future.done, stop, 30.0, what)
    return future.result()


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", required=True)
    parser.add_argument("--prefix", default="",
                        help="services under PREFIX/sim (default: sim/ in the node's namespace)")
    args = parser.parse_args()
    base = f"{args.prefix.rstrip('/')}/sim" if args.prefix else "sim"
    stop = init_ros()
    node = rclpy.create_node("step_driver")
    try:
        describe = node.create_client(DescribeEnv, f"{base}/describe")
        reset = node.create_client(ResetEnv, f"{base}/reset")
        step = node.create_client(StepEnv, f"{base}/step")
        for client in (describe, reset, step):
            if not client.wait_for_service(timeout_sec=30):
                print("driver: error: simulator services not found", file=sys.stderr)
                return 1
        spec = call(node, describe, DescribeEnv.Request(), stop, "describe")
        deadline = time.monotonic() + 60.0
        while spec.transition_subscribers < 1:
            if time.monotonic() > deadline:
                print("driver: error: no logger subscribed to the transitions in 60 s", file=sys.stderr)
                return 1
            time.sleep(0.05)
            spec = call(node, describe, DescribeEnv.Request(), stop, "describe")
        rng = np.random.default_rng(args.seed)
        low, high = np.array(spec.action_low), np.array(spec.action_high)
        call(node, reset, ResetEnv.Request(seed=-1), stop, "reset")
        received = []
        for _ in range(args.steps):
            request = StepEnv.Request(action=rng.uniform(low, high))
            response = call(node, step, request, stop, "step")
            if not response.success:
                print(f"driver: error: {response.error}", file=sys.stderr)
                return 1
            transition = transition_from_msg(response.transition)
            received.append(transition)
            if transition.done:
                call(node, reset, ResetEnv.Request(seed=-1), stop, "reset")
        arrays = TransitionArrays.from_transitions(received)
        np.savez(args.out, index=np.array([t.index for t in received]), **{
            name: getattr(arrays, name) for name in (
                "episode", "step", "observations", "actions", "rewards", "next_observations",
                "terminated", "truncated")
        })
        print(f"driver: sent {len(received)} steps", flush=True)
        return 0
    finally:
        shutdown_ros(node)


if __name__ == "__main__":
    sys.exit(main())
