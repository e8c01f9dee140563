"""Steps a robot spec's environment (dcur_nodes.robot_env over rclpy) with given actions; saves what it saw.

    python -m tests.helpers.robot_rollout SPEC.toml ACTIONS.npy OUT.npz [--resets-at 0,37]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import rclpy
from dcur_nodes.robot_env import RobotEnv
from gymnasium.wrappers import TimeLimit

from dcur_ros.errors import DcurError
from dcur_ros.robot import load_robot_spec
from dcur_ros.sim import Simulator


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("spec")
    parser.add_argument("actions")
    parser.add_argument("out")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rclpy.init()
    spec = load_robot_spec(args.spec)
    env = Simulator.over(TimeLimit(RobotEnv(spec), spec.max_episode_steps), spec.env_spec(), args.seed,
                         clip_actions=True)
    rows: dict[str, list] = {"obs": [], "obs2": [], "rew": [], "terminated": [], "truncated": [], "index": []}
    try:
        env.reset()
        for action in np.load(args.actions):
            t = env.step(action)
            for key, value in (("obs", t.observation), ("obs2", t.next_observation), ("rew", t.reward),
                               ("terminated", t.terminated), ("truncated", t.truncated), ("index", t.index)):
                rows[key].append(value)
            if t.done:
                env.reset()
    except DcurError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        env.close()
        rclpy.try_shutdown()
    np.savez(args.out, **{key: np.asarray(values) for key, values in rows.items()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
