"""What a receiver checks in a producer's transitions before it keeps them (logger, student).

A message off the wire is only as good as whoever sent it: a buggy driver, a stale
producer or a forger can send values that decode fine and still poison a bag or a
student. `TransitionCheck` holds the receiver's expectations and refuses, with a one-line
`InvalidTransition`, the first row that breaks one:

* the observation and action sizes are the environment's;
* every observation, action, reward and next observation is finite;
* the episode and step numbers agree with the transition before: a row either continues
  its episode (same episode, step + 1) or is step 0 of a later episode (a reset).

Only the first of these holds for data that is not in time order (a bag reordered by
reward keeps each tuple's original episode and step), so the order check can be turned
off (`in_time_order=False`). Nothing here imports rclpy.
"""

from __future__ import annotations

import numpy as np

from dcur_ros.errors import DcurError
from dcur_ros.transitions import TransitionArrays


class InvalidTransition(DcurError):
    """A received transition breaks what the receiver expects of it; it is not kept."""


class TransitionCheck:
    """A receiver's expectations of one stream of transitions; `check` each batch in order.

    `observation_dim`/`action_dim` of None are learnt from the first row checked.
    `source` names the stream in error messages. After `check(arrays)` returns, the
    last row of `arrays` is what the next row must follow (call it only for rows kept).
    """

    def __init__(self, observation_dim: int | None, action_dim: int | None, source: str,
                 in_time_order: bool = True) -> None:
        self.observation_dim = None if observation_dim is None else int(observation_dim)
        self.action_dim = None if action_dim is None else int(action_dim)
        self.source = source
        self.in_time_order = in_time_order
        self.last: tuple[int, int] | None = None
        """(episode, step) of the last row checked, or None before the first."""

    def check(self, arrays: TransitionArrays) -> None:
        """Raise InvalidTransition naming the first bad row of `arrays` (indices from first_index)."""
        if len(arrays) == 0:
            return
        self.check_rows(arrays.first_index, arrays.episode, arrays.step, arrays.observations, arrays.actions,
                        arrays.rewards, arrays.next_observations)

    def check_rows(self, first_index: int, episode: np.ndarray, step: np.ndarray, observations: np.ndarray,
                   actions: np.ndarray, rewards: np.ndarray, next_observations: np.ndarray) -> None:
        """`check` on column arrays (rows of `observations` etc.); what the logger's raw records give."""
        obs_dim, act_dim = int(observations.shape[1]), int(actions.shape[1])
        if self.observation_dim is None or self.action_dim is None:
            self.observation_dim, self.action_dim = obs_dim, act_dim
        if (obs_dim, act_dim) != (self.observation_dim, self.action_dim):
            self._fail(first_index, f"has observation size {obs_dim} and action size {act_dim}, the "
                                    f"environment's are {self.observation_dim} and {self.action_dim}")
        for name, values in (("observation", observations), ("action", actions), ("reward", rewards),
                             ("next observation", next_observations)):
            finite = np.isfinite(values)
            if not finite.all():
                bad = ~finite.reshape(len(finite), -1).all(axis=1)
                row = int(np.argmax(bad))
                value = np.asarray(values[row]).reshape(-1)[~finite[row].reshape(-1)][0]
                self._fail(first_index + row, f"has a {name} value that is not finite ({value})")
        if self.in_time_order:
            self._check_order(first_index, np.asarray(episode, dtype=np.int64),
                              np.asarray(step, dtype=np.int64))
        self.last = (int(episode[-1]), int(step[-1]))

    def _check_order(self, first_index: int, episode: np.ndarray, step: np.ndarray) -> None:
        if self.last is None:
            before_episode, before_step = np.int64(-1), np.int64(-1)  # the first row: any episode, step 0
            if first_index > 0:  # continuing a history whose last row is not known here (a resumed bag)
                before_episode, before_step = episode[0], step[0] - 1
        else:
            before_episode, before_step = np.int64(self.last[0]), np.int64(self.last[1])
        prev_episode = np.concatenate(([before_episode], episode[:-1]))
        prev_step = np.concatenate(([before_step], step[:-1]))
        continues = (episode == prev_episode) & (step == prev_step + 1)
        resets = (episode > prev_episode) & (step == 0)
        bad = ~(continues | resets)
        if bad.any():
            row = int(np.argmax(bad))
            before = ("the first transition" if row == 0 and self.last is None
                      else f"step {prev_step[row]} of episode {prev_episode[row]} before it")
            self._fail(first_index + row, f"is step {step[row]} of episode {episode[row]}, which does not "
                                          f"follow {before} (a step continues its episode by one, or starts "
                                          "a later one at step 0)")

    def _fail(self, index: int, what: str) -> None:
        raise InvalidTransition(f"{self.source}: transition {index} {what}; refused, nothing after it is "
                                "kept")
