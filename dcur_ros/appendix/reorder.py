"""Reorder teacher data by reward (DCUR appendix, "Reordering Tuples Based on Reward").

The curricula only ever restrict the student to a range of *consecutive* teacher
indices, so the order of the teacher data decides what a curriculum means. The paper
tried two alternatives to the natural (time) order:

* ``"reward"``: all tuples sorted by increasing reward, so r_i <= r_j for i < j;
* ``"episode_return"``: episodes ranked by their return (sum of rewards) and laid out
  in that order, each episode kept contiguous and in its own time order.

Both sorts are stable: ties keep the original (time) order. The result is reindexed
0..N-1, i.e. row i of the output is new teacher index i, so a curriculum applied to
it acts on the new order. The `episode` and `step` columns are carried over
unchanged: they still describe where each tuple was in the teacher's *original*
history, not its new position.
"""

from __future__ import annotations

import numpy as np

from dcur_ros.errors import DcurError
from dcur_ros.transitions import TransitionArrays

REORDER_KEYS = ("reward", "episode_return")
"""The orders `reorder` knows."""


def reorder_permutation(arrays: TransitionArrays, by: str) -> np.ndarray:
    """Row order (int64 indices into `arrays`) of the reordered data; see `reorder`."""
    if by not in REORDER_KEYS:
        raise DcurError(f"unknown reorder key {by!r}; choose one of {', '.join(REORDER_KEYS)}")
    rewards = np.asarray(arrays.rewards, dtype=np.float64)
    if len(arrays) == 0:
        return np.zeros(0, dtype=np.int64)
    if not np.isfinite(rewards).all():
        row = int(np.argmax(~np.isfinite(rewards)))
        raise DcurError(f"cannot reorder: reward of row {row} is not finite ({rewards[row]})")
    if by == "reward":
        return np.argsort(rewards, kind="stable").astype(np.int64)
    # An episode is identified by its episode number; its return is the sum of its rewards.
    # Sort keys, most significant last: episode return, then the episode's first row
    # (equal returns keep time order and never interleave), then the row itself.
    _, first_row, inverse = np.unique(arrays.episode, return_index=True, return_inverse=True)
    returns = np.zeros(first_row.shape[0], dtype=np.float64)
    np.add.at(returns, inverse, rewards)
    rows = np.arange(len(arrays), dtype=np.int64)
    return np.lexsort((rows, first_row[inverse], returns[inverse])).astype(np.int64)


def reorder(arrays: TransitionArrays, by: str) -> TransitionArrays:
    """The same tuples in a new order, reindexed from 0.

    `by` is ``"reward"`` (stable sort by increasing reward) or ``"episode_return"``
    (episodes by increasing return, each contiguous and in its time order; ties keep
    time order). `episode`/`step` keep their original values. Raises DcurError for an
    unknown `by` or a non-finite reward.
    """
    return arrays.take(reorder_permutation(arrays, by), first_index=0)
