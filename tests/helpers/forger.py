"""A plain rclpy program that is not part of a run and publishes into its streams (issue 20's forger).

`transitions`: once the run's logger has recorded R > 0 transitions (its latched
`logger/recorded`), publish COUNT well-formed forged transitions (reward 12345.0, indices
R..R+COUNT-1, the ones the logger is about to expect) on NAMESPACE/transitions.
`batch`: publish one forged TransitionBatch (reward 12345.0 from index 0) on
NAMESPACE/player/batches as soon as the player runs (its info) and a student reads the
batches. Either way it then stays until the run stops reading (or --linger, --timeout).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import rclpy
from dcur_interfaces.msg import PlayerInfo, TransitionBatch
from dcur_interfaces.msg import Transition as TransitionMsg
from dcur_nodes.common import LATCHED_QOS, LOSSLESS_QOS, init_ros, shutdown_ros
from dcur_nodes.player import INFO_QOS
from std_msgs.msg import UInt64

from dcur_ros.messages import fill_batch
from dcur_ros.transitions import TransitionArrays

FORGED_REWARD = 12345.0


def forged_transition(index: int, obs_dim: int, act_dim: int) -> TransitionMsg:
    return TransitionMsg(index=index, episode=index // 100, step=index % 100, observation=[0.0] * obs_dim,
                         action=[0.0] * act_dim, reward=FORGED_REWARD, next_observation=[0.0] * obs_dim)


def forged_batch(count: int, obs_dim: int, act_dim: int) -> TransitionBatch:
    arrays = TransitionArrays(
        first_index=0, episode=np.zeros(count, np.uint32), step=np.arange(count, dtype=np.uint32),
        observations=np.zeros((count, obs_dim)), actions=np.zeros((count, act_dim)),
        rewards=np.full(count, FORGED_REWARD), next_observations=np.zeros((count, obs_dim)),
        terminated=np.zeros(count, bool), truncated=np.zeros(count, bool))
    return fill_batch(TransitionBatch(), arrays)


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("stream", choices=("transitions", "batch"))
    parser.add_argument("--namespace", required=True)
    parser.add_argument("--count", type=int, default=400)
    parser.add_argument("--obs-dim", type=int, required=True)
    parser.add_argument("--act-dim", type=int, required=True)
    parser.add_argument("--timeout", type=float, default=120.0)
    parser.add_argument("--linger", type=float, default=None,
                        help="leave this many seconds after publishing (default: once nobody reads)")
    args = parser.parse_args()
    stop = init_ros()
    node = rclpy.create_node("forger", namespace=args.namespace)  # inside the run's namespace
    deadline = time.monotonic() + args.timeout
    try:
        if args.stream == "transitions":
            recorded: list[int] = []
            node.create_subscription(UInt64, "logger/recorded", lambda m: recorded.append(m.data),
                                     LATCHED_QOS)
            while not (recorded and recorded[-1] > 0):  # into a running teacher's stream
                if stop or time.monotonic() > deadline:
                    print("forger: error: the run's logger never recorded anything", file=sys.stderr)
                    return 1
                rclpy.spin_once(node, timeout_sec=0.05)
            publisher = node.create_publisher(TransitionMsg, "transitions", LOSSLESS_QOS)
            while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
                time.sleep(0.01)
            rclpy.spin_once(node, timeout_sec=0.05)  # the latest count on disk
            # Just ahead of what is on disk: the indices the logger is about to expect.
            for index in range(recorded[-1], recorded[-1] + args.count):
                publisher.publish(forged_transition(index, args.obs_dim, args.act_dim))
        else:
            infos: list = []
            node.create_subscription(PlayerInfo, "player/info", infos.append, INFO_QOS)
            publisher = node.create_publisher(TransitionBatch, "player/batches", LOSSLESS_QOS)
            while publisher.get_subscription_count() == 0 or not infos:  # a running player, and a student
                rclpy.spin_once(node, timeout_sec=0.02)
                if stop or time.monotonic() > deadline:
                    print("forger: error: no student subscribed to the player's batches", file=sys.stderr)
                    return 1
            publisher.publish(forged_batch(args.count, args.obs_dim, args.act_dim))
        print(f"forger: published on {publisher.topic_name}", flush=True)
        # Stay on the topic (an intruder that left at once might go unseen) until the run stops reading.
        if args.linger is not None:
            deadline = min(deadline, time.monotonic() + args.linger)
        while publisher.get_subscription_count() > 0 and not stop and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        return 0
    finally:
        shutdown_ros(node)


if __name__ == "__main__":
    sys.exit(main())
