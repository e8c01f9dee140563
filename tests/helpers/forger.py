"""A plain rclpy program that is not part of a run and sends into its exchanges (issue 20's forger).

It knows the run's namespace but not its token. `transitions`: once the run's logger has
recorded R > 0 transitions (its latched `logger/recorded`), ask it with `logger/record` to
record COUNT well-formed forged transitions (reward 12345.0, indices R..R+COUNT-1, the ones
it is about to expect). `fetch`: ask the run's player for data with `player/fetch`, as a
second student would. `server`: serve a second `player/fetch` whose replies carry forged
batches (reward 12345.0). Each then stays for --linger seconds (or until --timeout).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import rclpy
from dcur_interfaces.msg import PlayerInfo, TransitionBatch
from dcur_interfaces.srv import FetchBatch, Record
from dcur_nodes.common import LATCHED_QOS, init_ros, shutdown_ros
from std_msgs.msg import UInt64

from dcur_ros.messages import fill_batch
from dcur_ros.transitions import TransitionArrays

FORGED_REWARD = 12345.0


def forged_arrays(first: int, count: int, obs_dim: int, act_dim: int) -> TransitionArrays:
    index = np.arange(first, first + count)
    return TransitionArrays(
        first_index=first, episode=(index // 100).astype(np.uint32), step=(index % 100).astype(np.uint32),
        observations=np.zeros((count, obs_dim)), actions=np.zeros((count, act_dim)),
        rewards=np.full(count, FORGED_REWARD), next_observations=np.zeros((count, obs_dim)),
        terminated=np.zeros(count, bool), truncated=np.zeros(count, bool))


def forged_batch(count: int, obs_dim: int, act_dim: int) -> TransitionBatch:
    return fill_batch(TransitionBatch(), forged_arrays(0, count, obs_dim, act_dim))


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("stream", choices=("transitions", "fetch", "server"))
    parser.add_argument("--namespace", required=True)
    parser.add_argument("--count", type=int, default=400)
    parser.add_argument("--obs-dim", type=int, required=True)
    parser.add_argument("--act-dim", type=int, required=True)
    parser.add_argument("--timeout", type=float, default=120.0)
    parser.add_argument("--linger", type=float, default=5.0, help="stay this many seconds after sending")
    args = parser.parse_args()
    stop = init_ros()
    node = rclpy.create_node("forger", namespace=args.namespace)  # inside the run's namespace
    deadline = time.monotonic() + args.timeout
    try:
        if args.stream == "server":
            def answer(request, response):
                response.success = True
                response.info = PlayerInfo(total=args.count, curriculum="all", observation_dim=args.obs_dim,
                                           action_dim=args.act_dim)
                response.batch = forged_batch(args.count, args.obs_dim, args.act_dim)
                print("forger: answered a fetch", flush=True)
                return response

            node.create_service(FetchBatch, "player/fetch", answer)
            print("forger: serving player/fetch", flush=True)
            end = min(deadline, time.monotonic() + args.linger)
            while not stop and time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.1)
            return 0
        if args.stream == "transitions":
            recorded: list[int] = []
            node.create_subscription(UInt64, "logger/recorded", lambda m: recorded.append(m.data),
                                     LATCHED_QOS)
            while not (recorded and recorded[-1] > 0):  # into a running teacher's bag
                if stop or time.monotonic() > deadline:
                    print("forger: error: the run's logger never recorded anything", file=sys.stderr)
                    return 1
                rclpy.spin_once(node, timeout_sec=0.05)
            client = node.create_client(Record, "logger/record")
            request = Record.Request(producer="forger")
            forged = forged_arrays(recorded[-1], args.count, args.obs_dim, args.act_dim)
            fill_batch(request.transitions, forged)
        else:
            client = node.create_client(FetchBatch, "player/fetch")
            request = FetchBatch.Request(consumer="forger", step=10**6, first_index=0)
        client.wait_for_service(timeout_sec=args.timeout)
        future = client.call_async(request)
        print(f"forger: called {client.srv_name}", flush=True)
        end = min(deadline, time.monotonic() + args.linger)
        while not stop and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.1)
            if future.done() and future.result() is not None:
                print(f"forger: answered: {future.result().error}", flush=True)
                future = None
                break
        return 0
    finally:
        shutdown_ros(node)


if __name__ == "__main__":
    sys.exit(main())
