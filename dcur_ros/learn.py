"""The students: learn from the teacher's logged data under a data curriculum.

One loop, `run_students`, trains the M >= 1 members of one agent; a single student is a
cohort of one. The student clock t runs from `update_after` to
epochs * steps_per_epoch with one gradient update per t (DCUR appendix: so a student does
as many updates as the online teacher did; the first epoch has steps_per_epoch -
update_after of them). At each t member m's minibatch is drawn uniformly from its
curriculum window of the teacher data joined with all of its own buffer. With X% online,
every member also takes one exploring environment step every round(100 / X) updates into
its buffer, which is never discarded. All members act in one batched call, then each
steps its own online environment; all update in one call.

What each member draws, and from where, is kept per member: numpy `Generator(seed)`:
online exploration noise (TD3), then minibatch indices; the agent's torch generators of
the member (`dcur_ros.algos.agent`): its torch noise; its own online env (seed) and test
env (seed + 10000). The global torch generator is never used.

The loop can be checkpointed every K epochs and resumed (`CohortState`, a single run's
too): per member the own buffer, the numpy Generator, the online episode in progress and
both environments' `EnvState`; the caller saves the agent (weights, optimizers, torch
streams).

Test episodes (and the overlap measurement) run on an `Evaluator` (`dcur_ros.evaluation.scheduler`),
inline or beside the next epoch's training, with the same results and the same order of
effects as the teacher's (see `dcur_ros.teach`): every member's records, then the
checkpoint that covers them all.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from dcur_ros.algos.numerics import use_run_numerics
from dcur_ros.buffers import ReplayBuffer, TeacherData
from dcur_ros.cohort.data import CohortData, CohortSampler
from dcur_ros.config import TrainConfig
from dcur_ros.curriculum import online_interval
from dcur_ros.envstate import CountingEnv, EnvState
from dcur_ros.errors import DcurError
from dcur_ros.evaluation.episodes import (
    EpochRecord,
    collect_states,
    epoch_record,
    evaluate_members,
    mean_or_nan,
)
from dcur_ros.evaluation.scheduler import Evaluated, Evaluator, student_evaluation_mode
from dcur_ros.teach import check_spec
from dcur_ros.transitions import EnvPort, EnvSpec, EvaluationResult

if TYPE_CHECKING:
    from dcur_ros.algos import Agent


class StudentData(Protocol):
    """Where the student's teacher data comes from.

    `teacher` is the teacher data store; `window(t)` is the curriculum window
    [low, high) for the update at student time t. Over ROS, `window` may block until
    the teacher indices below `high` have arrived in `teacher`.
    """

    teacher: TeacherData

    def window(self, t: int) -> tuple[int, int]: ...


def check_teacher_data(teacher: TeacherData, spec: EnvSpec) -> None:
    """DcurError unless the teacher data fits `spec` and is not empty."""
    if (teacher.obs_dim, teacher.act_dim) != (spec.observation_dim, spec.action_dim):
        raise DcurError(
            f"teacher data has obs_dim={teacher.obs_dim}, act_dim={teacher.act_dim}, but "
            f"{spec.env_id} has obs_dim={spec.observation_dim}, act_dim={spec.action_dim}"
        )
    if teacher.n == 0:
        raise DcurError("teacher data is empty: nothing to learn from")


def measure_overlap(agent: Agent, test_env: EnvPort, teacher: TeacherData, window: tuple[int, int],
                    train_cfg: TrainConfig, seed: int, member: int = 0) -> float:
    """f_olap of member `member`'s states against the teacher's eligible window (paper appendix).

    If the window holds fewer teacher states than the student collected, the student
    states are subsampled to match (the classifier always sees two equal classes).
    """
    from dcur_ros.appendix.overlap import classifier_options, overlap_with_teacher

    if window[1] <= window[0]:
        return math.nan
    states = collect_states(agent, test_env, train_cfg.overlap_states, train_cfg.max_ep_len, member)
    return overlap_with_teacher(states, teacher, window, seed=seed,
                                **classifier_options(train_cfg)).overlap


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
    agent_state: dict[str, Any] | None = None
    """The agent's state dict at this epoch (None: the caller's agent as it is); not stored as loop state."""


CohortCheckpoint = Callable[[CohortState], None]


def run_students(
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
    evaluation: str = "inline",
) -> list[list[EpochRecord]]:
    """Train every member of `agent` (member m with `train_cfgs[m]`, `test_envs[m]`, ...).

    Returns each member's epoch records (from the first epoch run here). `online_percent`
    0 is purely offline (then `online_envs` may be None). The record of each epoch holds
    the curriculum window of the epoch's last update. Every `checkpoint_every` epochs (0:
    never) and after the last, `checkpoint` gets the loop's `CohortState`; with `resume`
    (the agent loaded, the environments restored to its states) the loop continues from
    it. `evaluation` (inline, concurrent or auto) says where the test episodes run; with
    the overlap measurement (`overlap_states` > 0), which is not thread-safe, it is always
    inline.
    """
    members = agent.members
    check_members(train_cfgs)
    if len(train_cfgs) != members or len(test_envs) != members:
        raise DcurError(f"a cohort of {members} needs {members} configs and test environments, got "
                        f"{len(train_cfgs)} and {len(test_envs)}")
    cfg = train_cfgs[0]
    evaluation = student_evaluation_mode(evaluation, cfg.overlap_states)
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
    test_envs = _TestEnvs([CountingEnv(env) for env in test_envs])
    if online:
        online_envs = [CountingEnv(env, track_episode=True) for env in online_envs]
    first_epoch = 1
    if resume is not None:
        students = _continue_from(resume, students, rngs, online_envs if online else None, test_envs.envs)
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

    def evaluate_epoch(epoch: int, sizes: list[int], windows: list[tuple[int, int]]) -> Callable:
        """Epoch `epoch`'s job: every member's test episodes, then (where measured) its overlap."""
        gradient_steps = max(0, epoch * cfg.steps_per_epoch - cfg.update_after)

        def job(policy: Agent, envs: _TestEnvs) -> tuple[list[EvaluationResult], list[float]]:
            evaluations = evaluate_members(policy, envs.envs, cfg.num_test_episodes, cfg.max_ep_len,
                                           epoch=epoch, env_steps=sizes, gradient_steps=gradient_steps,
                                           start_time=start_time)
            overlaps = [math.nan if c.overlap_states <= 0 else
                        measure_overlap(policy, envs.envs[m], data.teacher, windows[m], c,
                                        seed=c.seed + epoch, member=m) for m, c in enumerate(train_cfgs)]
            return evaluations, overlaps

        return job

    def finish_epoch(done: Evaluated) -> None:
        """Epoch k's effects, once its evaluation is done: every member's record, then the checkpoint."""
        evaluations, overlaps = done.result
        stats, windows, sizes, online_means, state = done.context
        for m in range(members):
            record = epoch_record(evaluations[m], stats[m], windows[m], sizes[m], online_means[m],
                                  overlaps[m])
            records[m].append(record)
            if on_epoch is not None:
                on_epoch(m, record, evaluations[m])
        # Every member's row of this epoch is written: the checkpoint covers them all.
        if state is not None:
            state.test_envs = done.test_env
            checkpoint(state)

    windows = data.windows(cfg.update_after)
    obs = np.zeros((members, spec.observation_dim), dtype=np.float64)
    ep_ret, ep_len = [0.0] * members, [0] * members
    if online and resume is not None:
        obs[...] = resume.observations
        ep_ret, ep_len = list(resume.ep_rets), list(resume.ep_lens)
    elif online:
        for m in range(members):
            obs[m] = online_envs[m].reset()
    # Closing the evaluator waits for the evaluations still running: no record is lost.
    with Evaluator(test_envs, evaluation, finish_epoch) as evaluator:
        for epoch in range(first_epoch, cfg.epochs + 1):
            epoch_end = epoch * cfg.steps_per_epoch
            # Epochs that end before update_after have no updates; they are still evaluated.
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
                evaluator.deliver()

            stats = agent.stats.take()
            sizes = [0 if s is None else s.size for s in students]
            policy, agent_state = evaluator.snapshot(agent, epoch)
            state = None
            if checkpoint is not None and checkpoint_every > 0 and (
                    epoch % checkpoint_every == 0 or epoch == cfg.epochs):
                state = CohortState(
                    epoch=epoch, rng_states=[rng.bit_generator.state for rng in rngs],
                    elapsed_s=time.monotonic() - start_time, test_envs=[],
                    # copy.copy(student): its first rows, which never change (the buffer only appends).
                    students=[copy.copy(student) for student in students] if online else None,
                    online_envs=[env.state(obs[m]) for m, env in enumerate(online_envs)] if online else None,
                    observations=obs.copy() if online else None, ep_rets=list(ep_ret), ep_lens=list(ep_len),
                    agent_state=agent_state)
            evaluator.submit(epoch, policy, evaluate_epoch(epoch, sizes, list(windows)),
                             (stats, list(windows), sizes, [mean_or_nan(r) for r in online_returns], state))
            online_returns = [[] for _ in range(members)]
            evaluator.deliver()
    return records


class _TestEnvs:
    """The members' test environments as the evaluator's one test environment (`state()`: each one's)."""

    def __init__(self, envs: list[CountingEnv]) -> None:
        self.envs = envs

    def state(self) -> list[EnvState]:
        return [env.state() for env in self.envs]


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
