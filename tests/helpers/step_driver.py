"""A small driver: N random actions through a simulator node's step service, recorded by a logger.

It hands every transition it received, and the episodes they finish, to the run's logger
through `LoggerClient` (`logger/record`, as the teacher does), and saves the transitions
(npz), so a test can compare them with the bag.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import rclpy
from dcur_interfaces.srv import DescribeEnv, ResetEnv, StepEnv
from dcur_nodes.common import init_ros, shutdown_ros, spin_until, transition_from_msg
from dcur_nodes.transport.recording import LoggerClient
from rclpy.parameter import Parameter

from dcur_ros.transitions import EpisodeResult, TransitionArrays


def call(node, client, request, stop, what, executor):
    future = client.call_async(request)
    spin_until(node, future.done, stop, 30.0, what, executor=executor)
    return future.result()


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", required=True)
    parser.add_argument("--prefix", default="",
                        help="services under PREFIX/sim (default: sim/ in the node's namespace)")
    parser.add_argument("--token", default="", help="the run's token (the logger's run_token)")
    args = parser.parse_args()
    base = f"{args.prefix.rstrip('/')}/sim" if args.prefix else "sim"
    stop = init_ros()
    overrides = [Parameter("run_token", value=args.token)] if args.token else []
    node = rclpy.create_node("step_driver", namespace=args.prefix or None, parameter_overrides=overrides,
                             automatically_declare_parameters_from_overrides=True)
    executor = rclpy.executors.SingleThreadedExecutor()  # every call spins it: the node is in no other
    executor.add_node(node)
    try:
        describe = node.create_client(DescribeEnv, f"{base}/describe")
        reset = node.create_client(ResetEnv, f"{base}/reset")
        step = node.create_client(StepEnv, f"{base}/step")
        for client in (describe, reset, step):
            if not client.wait_for_service(timeout_sec=30):
                print("driver: error: simulator services not found", file=sys.stderr)
                return 1
        spec = call(node, describe, DescribeEnv.Request(), stop, "describe", executor)
        logger = LoggerClient(node, executor, stop, batch=256, timeout_s=60.0)
        started, episode_return, episode_length = time.monotonic(), 0.0, 0
        rng = np.random.default_rng(args.seed)
        low, high = np.array(spec.action_low), np.array(spec.action_high)
        call(node, reset, ResetEnv.Request(seed=-1), stop, "reset", executor)
        received = []
        for _ in range(args.steps):
            request = StepEnv.Request(action=rng.uniform(low, high))
            response = call(node, step, request, stop, "step", executor)
            if not response.success:
                print(f"driver: error: {response.error}", file=sys.stderr)
                return 1
            transition = transition_from_msg(response.transition)
            received.append(transition)
            logger.write_transition(transition)
            episode_return, episode_length = episode_return + transition.reward, episode_length + 1
            if transition.done:
                logger.write_episode(EpisodeResult(
                    episode=transition.episode, episode_return=episode_return, length=episode_length,
                    first_index=transition.index - episode_length + 1, end_index=transition.index + 1,
                    terminated=transition.terminated, truncated=not transition.terminated,
                    wall_time=time.monotonic() - started))
                episode_return, episode_length = 0.0, 0
                call(node, reset, ResetEnv.Request(seed=-1), stop, "reset", executor)
        logger.flush()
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
