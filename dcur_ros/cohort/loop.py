"""The student loop of `dcur_ros.learn.run_student`, for every member of a cohort at once.

The members share the student clock t (update_after to epochs * steps_per_epoch) and
everything else of the loop; each has its own curriculum window, buffer, environments,
seed and random streams. Per step, as in a single run: the online step (every member
acts in one batched call, then steps its own online environment), each member's
minibatch from its own window (`CohortSampler`), and one batched update. After every
epoch the members' test episodes run together (`evaluate_members`) and each member's
epoch record goes to `on_epoch(m, record, evaluation)`.

What each member draws, and from where, is kept per member:
numpy `Generator(seed)`: online exploration noise (TD3), then minibatch indices;
the agent's torch generators of the member (`dcur_ros.algos.agent`): its torch noise;
its own online env (seed) and test env (seed + 10000). The global torch generator is
never used.

Like a single student's, the loop can be checkpointed every K epochs and resumed
(`CohortState`, written by `dcur_ros.results.cohort_resume.CohortCheckpointer`): after
an epoch's last member has been logged, the loop hands over what it carries into the
next epoch, per member; the caller saves the agent (weights, optimizers, torch streams).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dcur_ros.algos import Agent
from dcur_ros.algos.numerics import use_run_numerics
from dcur_ros.buffers import ReplayBuffer
from dcur_ros.cohort.data import CohortData, CohortSampler
from dcur_ros.config import TrainConfig
from dcur_ros.envstate import CountingEnv, EnvState
from dcur_ros.errors import DcurError
from dcur_ros.evaluation import EpochRecord, epoch_record, evaluate_members, mean_or_nan
from dcur_ros.evaluator import policy_snapshot
from dcur_ros.learn import check_teacher_data, measure_overlap, online_interval
from dcur_ros.teach import check_spec
from dcur_ros.transitions import EnvPort, EvaluationResult

OnMemberEpoch = Callable[[int, EpochRecord, EvaluationResult], None]
"""Called after every epoch for every member m with its log row and its test episodes."""

SHARED_TRAIN_FIELDS = ("epochs", "steps_per_epoch", "update_after", "update_every", "num_test_episodes",
                       "max_ep_len", "torch_threads", "overlap_states")
"""TrainConfig fields every member of a cohort must share (the loop is one)."""


def check_members(train_cfgs: Sequence[TrainConfig]) -> None:
    """DcurError unless the members' loop settings agree on SHARED_TRAIN_FIELDS."""
    if not train_cfgs:
        raise DcurError("a cohort needs at least one member")
    first = train_cfgs[0]
    for cfg in train_cfgs:
        cfg.validate()
        for name in SHARED_TRAIN_FIELDS:
            if getattr(cfg, name) != getattr(first, name):
                raise DcurError(f"the members of a cohort must share {name}: got {getattr(first, name)} "
                                f"and {getattr(cfg, name)}")


@dataclass
class CohortState:
    """The cohort loop after `epoch` epochs: all but the agent needed to continue exactly.

    Every list has one entry per member, in member order; the online parts are None when
    the cohort learns offline.
    """

    epoch: int
    rng_states: list[dict[str, Any]]
    """Each member's numpy Generator (exploration noise, minibatch indices)."""
    elapsed_s: float
    test_envs: list[EnvState]
    """Each member's test environment after this epoch's test episodes (and overlap measurement)."""
    students: list[ReplayBuffer] | None = None
    """Each member's own online buffer."""
    online_envs: list[EnvState] | None = None
    """Each member's online environment, its episode in progress included."""
    observations: np.ndarray | None = None
    """(M, obs_dim) float64: where each member's online episode is."""
    ep_rets: list[float] | None = None
    ep_lens: list[int] | None = None


CohortCheckpoint = Callable[[CohortState], None]


def run_cohort(
    agent: Agent,
    train_cfgs: Sequence[TrainConfig],
    data: CohortData,
    online_envs: Sequence[EnvPort] | None,
    online_percent: float,
    test_envs: Sequence[EnvPort],
    on_epoch: OnMemberEpoch | None = None,
    checkpoint: CohortCheckpoint | None = None,
    checkpoint_every: int = 0,
    resume: CohortState | None = None,
) -> list[list[EpochRecord]]:
    """Train every member of `agent` (member m with `train_cfgs[m]`, `test_envs[m]`, ...).

    Returns each member's epoch records (from the first epoch run here); they equal
    `run_student`'s for that member alone (see `dcur_ros.cohort` for when they are bitwise
    equal). Every `checkpoint_every` epochs (0: never) and after the last, `checkpoint`
    gets the loop's `CohortState`; with `resume` (the agent loaded, the environments
    restored to its states) the loop continues from it.
    """
    members = agent.members
    check_members(train_cfgs)
    if len(train_cfgs) != members or len(test_envs) != members:
        raise DcurError(f"a cohort of {members} needs {members} configs and test environments, got "
                        f"{len(train_cfgs)} and {len(test_envs)}")
    cfg = train_cfgs[0]
    spec = test_envs[0].spec
    for env in test_envs:
        check_spec(agent, env.spec, "test environment")
    check_teacher_data(data.teacher, spec)
    interval = 0
    students: list[ReplayBuffer | None] = [None] * members
    total_steps = cfg.epochs * cfg.steps_per_epoch
    online = bool(online_percent)
    if online:
        interval = online_interval(online_percent)
        if online_envs is None or len(online_envs) != members:
            raise DcurError(f"{online_percent}% online needs an online environment per member")
        for env in online_envs:
            check_spec(agent, env.spec, "online environment")
        capacity = math.ceil((total_steps - cfg.update_after) / interval)
        students = [ReplayBuffer(spec.observation_dim, spec.action_dim, capacity) for _ in range(members)]
    use_run_numerics(cfg.torch_threads)
    rngs = [np.random.default_rng(c.seed) for c in train_cfgs]
    # Counted, so that a checkpoint can say where each environment is (`EnvState`).
    test_envs = [CountingEnv(env) for env in test_envs]
    if online:
        online_envs = [CountingEnv(env, track_episode=True) for env in online_envs]
    first_epoch = 1
    if resume is not None:
        students = _continue_from(resume, students, rngs, online_envs if online else None, test_envs)
        first_epoch = resume.epoch + 1
    sampler = CohortSampler(data.teacher, students, rngs, agent.batch_size, agent.device)
    shapers = None
    if any(c.time_shaping_alpha > 0 for c in train_cfgs):
        from dcur_ros.appendix.shaping import make_time_shaper

        # Each member's own predictor (its seed); leaves every torch stream untouched.
        shapers = [make_time_shaper(data.teacher, c) if c.time_shaping_alpha > 0 else None
                   for c in train_cfgs]

    start_time = time.monotonic() - (0.0 if resume is None else resume.elapsed_s)
    records: list[list[EpochRecord]] = [[] for _ in range(members)]
    online_returns: list[list[float]] = [[] for _ in range(members)]
    windows = data.windows(cfg.update_after)
    obs = np.zeros((members, spec.observation_dim), dtype=np.float64)
    ep_ret, ep_len = [0.0] * members, [0] * members
    if online and resume is not None:
        obs[...] = resume.observations
        ep_ret, ep_len = list(resume.ep_rets), list(resume.ep_lens)
    elif online:
        for m in range(members):
            obs[m] = online_envs[m].reset()
    for epoch in range(first_epoch, cfg.epochs + 1):
        epoch_end = epoch * cfg.steps_per_epoch
        for t in range(max(cfg.update_after, epoch_end - cfg.steps_per_epoch), epoch_end):
            if online and (t - cfg.update_after) % interval == 0:
                actions = agent.act(obs, False, rngs)
                for m in range(members):
                    transition = online_envs[m].step(actions[m])
                    students[m].add(transition.observation, transition.action, transition.reward,
                                    transition.next_observation, transition.terminated)
                    ep_ret[m] += transition.reward
                    ep_len[m] += 1
                    obs[m] = transition.next_observation
                    if transition.done or ep_len[m] >= cfg.max_ep_len:
                        online_returns[m].append(ep_ret[m])
                        obs[m] = online_envs[m].reset()
                        ep_ret[m], ep_len[m] = 0.0, 0

            windows = data.windows(t)
            columns = sampler.draw(windows)
            if shapers is not None:
                for m, shaper in enumerate(shapers):
                    if shaper is not None:
                        columns[2][m] = shaper.shape(sampler.member_batch(columns, m)).rew.numpy()
            agent.update(sampler.upload(columns), t)

        stats = agent.stats.take()
        sizes = [0 if s is None else s.size for s in students]
        policy, _ = policy_snapshot(agent, epoch, deep=False)
        evaluations = evaluate_members(policy, test_envs, cfg.num_test_episodes, cfg.max_ep_len, epoch=epoch,
                                       env_steps=sizes, gradient_steps=max(0, epoch_end - cfg.update_after),
                                       start_time=start_time)
        for m in range(members):
            overlap = math.nan
            if train_cfgs[m].overlap_states > 0:
                overlap = measure_overlap(policy, test_envs[m], data.teacher, windows[m], train_cfgs[m],
                                          seed=train_cfgs[m].seed + epoch, member=m)
            record = epoch_record(evaluations[m], stats[m], windows[m], sizes[m],
                                  mean_or_nan(online_returns[m]), overlap)
            records[m].append(record)
            online_returns[m].clear()
            if on_epoch is not None:
                on_epoch(m, record, evaluations[m])
        # Every member's row of this epoch is written: the checkpoint covers them all.
        if checkpoint is not None and checkpoint_every > 0 and (
                epoch % checkpoint_every == 0 or epoch == cfg.epochs):
            checkpoint(CohortState(
                epoch=epoch, rng_states=[rng.bit_generator.state for rng in rngs],
                elapsed_s=time.monotonic() - start_time, test_envs=[env.state() for env in test_envs],
                # copy.copy(student): its first rows, which never change (the buffer only appends).
                students=[copy.copy(student) for student in students] if online else None,
                online_envs=[env.state(obs[m]) for m, env in enumerate(online_envs)] if online else None,
                observations=obs.copy() if online else None, ep_rets=list(ep_ret), ep_lens=list(ep_len)))
    return records


def _continue_from(resume: CohortState, students: list[ReplayBuffer | None], rngs: list[np.random.Generator],
                   online_envs: list[CountingEnv] | None,
                   test_envs: list[CountingEnv]) -> list[ReplayBuffer | None]:
    """Bring the loop's per-member state to `resume`'s; returns the members' online buffers."""
    members = len(rngs)
    if len(resume.rng_states) != members or len(resume.test_envs) != members:
        raise DcurError(f"the checkpoint holds {len(resume.rng_states)} members, the cohort has {members}")
    if (resume.students is None) != (online_envs is None):
        raise DcurError("the checkpoint's online setting differs from the cohort's")
    for rng, state in zip(rngs, resume.rng_states, strict=True):
        rng.bit_generator.state = state
    for env, state in zip(test_envs, resume.test_envs, strict=True):
        env.continue_from(state)
    if online_envs is None:
        return students
    for fresh, saved in zip(students, resume.students, strict=True):
        if (saved.capacity, saved.obs_dim, saved.act_dim) != (fresh.capacity, fresh.obs_dim, fresh.act_dim):
            raise DcurError("the checkpoint's student buffers do not fit this cohort")
    for env, state in zip(online_envs, resume.online_envs, strict=True):
        env.continue_from(state)
    return list(resume.students)
