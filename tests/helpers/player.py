"""A teacher bag, the player node and a PlayerFeed as the player tests and the transport tests use them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from dcur_nodes.transport.feed import PlayerFeed

from dcur_ros.bag import BagWriter
from dcur_ros.transitions import Transition, TransitionArrays

N, OBS, ACT = 3000, 11, 3
START, EVERY = 100, 50


def write_bag(path: Path, arrays: TransitionArrays) -> Path:
    provenance = {"env_id": "Hopper-v5", "observation_dim": arrays.observation_dim,
                  "action_dim": arrays.action_dim, "producer": "in-process"}
    with BagWriter(path, provenance) as writer:
        for i in range(len(arrays)):
            writer.write_transition(Transition(
                index=i, episode=int(arrays.episode[i]), step=int(arrays.step[i]),
                observation=arrays.observations[i], action=arrays.actions[i],
                reward=float(arrays.rewards[i]), next_observation=arrays.next_observations[i],
                terminated=bool(arrays.terminated[i]), truncated=bool(arrays.truncated[i]),
            ))
    return path


def start_player(processes, bag: Path, curriculum: str, name: str = "player", *options: str):
    return processes.dcur(name, "node", "player", "--bag", str(bag), "--curriculum", curriculum,
                          "--start-step", str(START), "--refresh-every", str(EVERY), "--chunk-size", "700",
                          *options)


def make_feed(node, executor, **kwargs) -> PlayerFeed:
    options = {"start_step": START, "refresh_every": EVERY, "startup_timeout_s": 60.0,
               "window_timeout_s": 20.0, **kwargs}
    return PlayerFeed(node, executor, (OBS, ACT), **options)


def assert_same_rows(feed: PlayerFeed, arrays: TransitionArrays) -> None:
    teacher, n = feed.teacher, feed.teacher.size
    np.testing.assert_array_equal(teacher.obs_buf[:n], arrays.observations[:n].astype(np.float32))
    np.testing.assert_array_equal(teacher.act_buf[:n], arrays.actions[:n].astype(np.float32))
    np.testing.assert_array_equal(teacher.rew_buf[:n], arrays.rewards[:n].astype(np.float32))
    np.testing.assert_array_equal(teacher.obs2_buf[:n], arrays.next_observations[:n].astype(np.float32))
    np.testing.assert_array_equal(teacher.done_buf[:n], arrays.terminated[:n].astype(np.float32))
