"""Test episodes off the training path: an evaluator that owns the test environment.

At the end of epoch k the loop hands the evaluator a *policy snapshot* (a deep copy of
the agent, taken right then) and a job (the test episodes, for a student maybe the
overlap measurement). The evaluator runs the job on its own test environment and gives
back, in epoch order, what the job returned and the test environment's `EnvState` after
it. `inline` runs the job at once, in the caller's thread; `concurrent` runs it on one
background thread while epoch k+1 trains, one job at a time in submission order, so the
test environment sees exactly the episodes it would see inline.

A thread, not a process: the heavy parts of both sides release the GIL (torch's kernels,
MuJoCo's `mj_step`), and a thread shares the test environment the launcher already built
and restored, with no pickled snapshots and no environment rebuilt in a child. Neither
helps when no core is free (a sweep running N jobs on N cores), hence `auto` and the run
option `evaluation` (`dcur_ros.run`).

Both modes give identical results, bit for bit: the snapshot is taken at the same point
and only read by the job; evaluation draws from none of the training streams (TD3's and
SAC's deterministic `act` draws nothing, and a BCQ snapshot's `act_generators` are
reseeded with `evaluation_seed(seed, epoch)`); and the results are emitted by the
caller's thread, in epoch order. Always inline, as not thread-safe: the student's overlap
measurement (`train.overlap_states > 0`, whose classifier forks the global torch RNG the
training thread draws from) and test episodes over the simulator's services (`test_env:
simulator` over ROS, sharing the node's executor with the training environment).
"""

from __future__ import annotations

import copy
import os
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Generic, TypeVar

import numpy as np

from dcur_ros.envstate import CountingEnv, EnvState
from dcur_ros.errors import DcurError

if TYPE_CHECKING:
    from dcur_ros.algos import Agent

EVALUATION_MODES = ("inline", "concurrent", "auto")
"""`inline`: test episodes at the end of each epoch; `concurrent`: beside the next epoch's
training; `auto`: concurrent when this process may use at least two cores."""

Result = TypeVar("Result")
Job = Callable[["Agent", CountingEnv], Result]
"""What runs on the test environment: `job(policy_snapshot, test_env)`."""


def check_evaluation_mode(mode: str) -> str:
    """`mode` if it is one of EVALUATION_MODES; DcurError otherwise."""
    if mode not in EVALUATION_MODES:
        raise DcurError(f"evaluation is one of {', '.join(EVALUATION_MODES)}, got {mode!r}")
    return mode


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def resolve_evaluation_mode(mode: str, cores: int | None = None) -> str:
    """`inline` or `concurrent`: `auto` is concurrent when at least 2 cores are usable."""
    check_evaluation_mode(mode)
    if mode != "auto":
        return mode
    return "concurrent" if (usable_cores() if cores is None else cores) >= 2 else "inline"


def student_evaluation_mode(mode: str, overlap_states: int) -> str:
    """`mode` for a student; with the overlap measurement (not thread-safe) always inline.

    DcurError when `mode` is not a mode, or asks for concurrent evaluation with overlap.
    """
    check_evaluation_mode(mode)
    if overlap_states <= 0:
        return mode
    if mode == "concurrent":
        raise DcurError("the overlap measurement (overlap_states > 0) runs inline; "
                        "use evaluation inline or auto")
    return "inline"


def evaluation_seed(seed: int, epoch: int) -> int:
    """The seed of epoch `epoch`'s test-time randomness (BCQ's latents): 63 bits from (seed, epoch)."""
    entropy = int(seed) & (2**64 - 1)
    state = np.random.SeedSequence(entropy, spawn_key=(0xE7A1, int(epoch))).generate_state(2, np.uint32)
    return (int(state[0]) << 31) ^ int(state[1])


def policy_snapshot(agent: Agent, epoch: int, deep: bool = True) -> tuple[Agent, dict[str, Any]]:
    """The agent to test epoch `epoch` with, and the agent's state dict at this moment.

    `deep`: a deep copy, which later training never changes (concurrent evaluation); the
    state dict (for a checkpoint of this epoch) then refers to the copy's tensors. Without
    `deep` (inline evaluation, done before training goes on) a shallow copy sharing the
    agent's networks is enough. Either way a BCQ snapshot draws member m's test latents
    from a generator of its own started at `evaluation_seed(seeds[m], epoch)`, so test
    episodes leave the members' own streams alone.
    """
    snapshot = copy.deepcopy(agent) if deep else copy.copy(agent)
    agent_state = snapshot.state_dict()
    act_generators = getattr(agent, "act_generators", None)
    if act_generators is not None:
        import torch

        snapshot.act_generators = [torch.Generator(device=g.device).manual_seed(evaluation_seed(seed, epoch))
                                   for g, seed in zip(act_generators, agent.seeds, strict=True)]
    return snapshot, agent_state


@dataclass
class Evaluated(Generic[Result]):
    """A finished job: its epoch, what it returned, the test env after it, the caller's context."""

    epoch: int
    result: Result
    test_env: EnvState
    context: Any


class Evaluator(Generic[Result]):
    """Runs jobs on `test_env`, inline or on a background thread; `on_done` gets them in order.

    `submit` hands over a job; `deliver()` passes every job done so far, oldest first,
    to `on_done` (never waiting); `close()` waits for the rest and delivers them too.
    As a context manager it closes on the way out, also when the loop raised: the
    evaluation in flight is finished and delivered, never lost.
    """

    def __init__(self, test_env: CountingEnv, mode: str, on_done: Callable[[Evaluated], None]) -> None:
        self.test_env = test_env
        self.mode = resolve_evaluation_mode(mode)
        self.on_done = on_done
        self.pending: deque[tuple[int, Future, Any]] = deque()
        self.pool = None
        if self.mode == "concurrent":
            self.pool = ThreadPoolExecutor(1, thread_name_prefix="dcur-eval")

    def snapshot(self, agent: Agent, epoch: int) -> tuple[Agent, dict[str, Any]]:
        """`policy_snapshot` as this evaluator needs it: a deep copy only when running beside training."""
        return policy_snapshot(agent, epoch, deep=self.pool is not None)

    def _run(self, job: Job, policy: Agent) -> tuple[Result, EnvState]:
        result = job(policy, self.test_env)
        return result, self.test_env.state()

    def submit(self, epoch: int, policy: Agent, job: Job, context: Any = None) -> None:
        """Run `job(policy, test_env)`: now (inline), or after the jobs before it (on the thread)."""
        if self.pool is not None:
            future = self.pool.submit(self._run, job, policy)
        else:
            future = Future()
            future.set_result(self._run(job, policy))
        self.pending.append((epoch, future, context))

    def deliver(self, wait: bool = False) -> None:
        """Hand the jobs done so far (all of them with `wait`) to `on_done`; a job's error is raised here."""
        while self.pending and (wait or self.pending[0][1].done()):
            epoch, future, context = self.pending[0]
            result, test_env = future.result()
            self.pending.popleft()
            self.on_done(Evaluated(epoch, result, test_env, context))

    def close(self) -> None:
        """Wait for every job, deliver it, end the thread."""
        try:
            self.deliver(wait=True)
        finally:
            if self.pool is not None:
                self.pool.shutdown(wait=True)

    def __enter__(self) -> Evaluator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def test_episodes(episodes: int, max_ep_len: int, epoch: int, env_steps: int, gradient_steps: int,
                  start_time: float) -> Job:
    """The job of an epoch's test episodes: `evaluate` with the epoch's counters fixed now."""
    from dcur_ros.evaluation.episodes import evaluate

    def job(policy: Agent, test_env: CountingEnv) -> Any:
        return evaluate(policy, test_env, episodes, max_ep_len, epoch=epoch, env_steps=env_steps,
                        gradient_steps=gradient_steps, start_time=start_time)

    return job
