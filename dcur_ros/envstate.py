"""An environment's state at a checkpoint, and how to bring a fresh one back to it exactly.

What must be saved for a teacher's (or student's) environment to continue bit for bit
after a checkpoint taken mid-episode? Not the simulator's internals (MuJoCo's full
integration state, warm starts, wrappers' counters, a classic-control env's fields):
those differ per environment. Replay instead. A `Simulator`'s history is determined by
its seed, the number of `reset`s, and the actions of the current episode:

* every reset after the first continues the environment's own random stream, and the
  environments used here draw from it only in `reset` (their steps are deterministic
  functions of state and action), so the stream after k resets is reproduced by
  seeding and resetting k times;
* the current episode is reproduced by stepping its actions again, the float64
  actions that were applied (kept by the loop; replay buffers store float32).

`EnvState` records those numbers and actions, plus the observation the environment
must then be at, which `restore_simulator` checks: an environment whose steps do draw
from its random stream is refused with a one-line error instead of continuing from a
different state. Test environments only ever start episodes with `reset`, so their
state is their reset count. `CountingEnv` counts the resets of any `EnvPort`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dcur_ros.acting import Segment, SegmentPort, SegmentResult, take_steps
from dcur_ros.errors import DcurError
from dcur_ros.transitions import EnvPort, EnvSpec, Transition


@dataclass
class EnvState:
    """Where an environment is: resets so far, and the current episode's first index and actions."""

    resets: int = 0
    next_index: int = 0
    """Transitions stepped so far (the next transition's index)."""
    episode_first_index: int = 0
    actions: list[list[float]] = field(default_factory=list)
    """The current episode's actions so far, as applied (float64)."""
    observation: list[float] | None = None
    """The observation the environment is at (None: not checked, e.g. a test environment)."""

    def to_dict(self) -> dict[str, Any]:
        return {"resets": self.resets, "next_index": self.next_index,
                "episode_first_index": self.episode_first_index, "actions": self.actions,
                "observation": self.observation}

    @classmethod
    def from_dict(cls, document: dict[str, Any]) -> EnvState:
        try:
            return cls(resets=int(document["resets"]), next_index=int(document.get("next_index", 0)),
                       episode_first_index=int(document.get("episode_first_index", 0)),
                       actions=[[float(x) for x in a] for a in document.get("actions") or []],
                       observation=None if document.get("observation") is None
                       else [float(x) for x in document["observation"]])
        except (KeyError, TypeError, ValueError) as exc:
            raise DcurError(f"an environment state needs resets, next_index, ...: {exc}") from None


class CountingEnv:
    """An `EnvPort` that counts resets (and, for a training env, the current episode's actions)."""

    def __init__(self, env: EnvPort, resets: int = 0, track_episode: bool = False) -> None:
        self.env = env
        self.spec: EnvSpec = env.spec
        self.resets = int(resets)
        self.track_episode = track_episode
        self.actions: list[np.ndarray] = []
        self.next_index = 0
        self.episode_first_index = 0

    def reset(self) -> np.ndarray:
        obs = self.env.reset()
        self._count_reset()
        return obs

    def step(self, action: np.ndarray) -> Transition:
        transition = self.env.step(action)
        self._count_step(transition)
        return transition

    def act_segment(self, segment: Segment, observation: np.ndarray, agent: Any,
                    rng: np.random.Generator) -> SegmentResult:
        """A segment's steps (`dcur_ros.acting`), counted as if they had been taken one by one here."""
        if not isinstance(self.env, SegmentPort):
            return take_steps(self, segment, observation, agent, rng)
        result = self.env.act_segment(segment, observation, agent, rng)
        for transition, length in zip(result.transitions, result.episode_lengths, strict=True):
            self._count_step(transition)
            if length == 0:
                self._count_reset()
        return result

    def _count_reset(self) -> None:
        self.resets += 1
        self.actions = []
        self.episode_first_index = self.next_index

    def _count_step(self, transition: Transition) -> None:
        if self.track_episode:
            self.actions.append(np.array(transition.action, dtype=np.float64))
        self.next_index = int(transition.index) + 1

    def state(self, observation: np.ndarray | None = None) -> EnvState:
        return EnvState(resets=self.resets, next_index=self.next_index,
                        episode_first_index=self.episode_first_index,
                        actions=[a.tolist() for a in self.actions],
                        observation=None if observation is None
                        else np.asarray(observation, dtype=np.float64).tolist())

    def continue_from(self, state: EnvState) -> None:
        """Take over the counts and episode of `state` (the wrapped env was restored to it)."""
        self.resets = state.resets
        self.next_index = state.next_index
        self.episode_first_index = state.episode_first_index
        self.actions = [np.asarray(a, dtype=np.float64) for a in state.actions]


def restore_simulator(sim: Any, state: EnvState, what: str = "environment") -> None:
    """Bring a fresh `dcur_ros.sim.Simulator` (same id and seed) to `state` by replay.

    Resets `state.resets` times (the first seeded), numbering the last episode's
    transitions from `state.episode_first_index`, then steps the episode's actions.
    DcurError if the result is not `state` (a different observation or index).
    """
    if state.resets <= 0:
        if state.actions or state.next_index:
            raise DcurError(f"{what}: a state with steps but no reset cannot be restored")
        return
    obs = None
    for number in range(state.resets):
        if number == state.resets - 1:
            sim.next_index = state.episode_first_index
        obs = sim.reset()
    for action in state.actions:
        transition = sim.step(np.asarray(action, dtype=np.float64))
        if transition.done:
            raise DcurError(f"{what}: replaying the current episode ended it early; the environment does "
                            "not replay deterministically, so this checkpoint cannot be resumed")
        obs = transition.next_observation
    if state.actions and sim.next_index != state.next_index:
        raise DcurError(f"{what}: replay reached index {sim.next_index}, the checkpoint says "
                        f"{state.next_index}")
    if not state.actions:
        sim.next_index = state.next_index
    if state.observation is not None and not np.array_equal(np.asarray(obs, dtype=np.float64),
                                                            np.asarray(state.observation)):
        raise DcurError(f"{what} {sim.spec.env_id}: replaying {state.resets} resets and "
                        f"{len(state.actions)} steps gave another observation than the checkpoint's; "
                        "its steps are not deterministic, so this checkpoint cannot be resumed")
