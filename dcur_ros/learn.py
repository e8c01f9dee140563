"""The student: learn from the teacher's logged data under a data curriculum.

The student clock t runs from `update_after` to epochs * steps_per_epoch with one
gradient update per t (DCUR appendix: so a student does as many updates as the
online teacher did; the first epoch has steps_per_epoch - update_after of them).
At each t the minibatch is drawn uniformly from the curriculum window of the
teacher data joined with all of the student's own buffer. With X% online, the
student also takes one exploring environment step every round(100 / X) updates
into that buffer, which is never discarded.

Like the teacher's, the loop can be checkpointed every K epochs and resumed
(`StudentState`): agent (saved by the caller), the student's own buffer, the RNGs, the
online episode in progress and both environments' `EnvState`.

Test episodes (and the overlap measurement) run on an `Evaluator`
(`dcur_ros.evaluator`), inline or beside the next epoch's training, with the same
results and the same order of effects as the teacher's (see `dcur_ros.teach`).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import torch

from dcur_ros.algos.agent import one_member
from dcur_ros.buffers import MixedSampler, ReplayBuffer, TeacherData
from dcur_ros.config import TrainConfig
from dcur_ros.curriculum import CurriculumSchedule
from dcur_ros.envstate import CountingEnv, EnvState
from dcur_ros.errors import DcurError
from dcur_ros.evaluation import EpochRecord, collect_states, epoch_record, evaluate, mean_or_nan
from dcur_ros.evaluator import Evaluated, Evaluator, student_evaluation_mode
from dcur_ros.teach import OnEpoch, check_spec, seed_run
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


@dataclass
class StudentState:
    """The student loop after `epoch` epochs: everything but the agent needed to continue exactly."""

    epoch: int
    rng_state: dict[str, Any]
    torch_rng_state: torch.Tensor
    elapsed_s: float
    test_env: EnvState | None
    """The test environment after this epoch's evaluation (filled in when that is done)."""
    student: ReplayBuffer | None = None
    """The student's own online buffer (None when offline)."""
    online_env: EnvState | None = None
    observation: np.ndarray | None = None
    ep_ret: float = 0.0
    ep_len: int = 0
    extra: dict[str, Any] = field(default_factory=dict)
    agent_state: dict[str, Any] | None = None
    """The agent's state dict at this epoch (None: the caller's agent as it is); not stored as loop state."""


StudentCheckpoint = Callable[[StudentState], None]


class InProcessStudentData:
    """All teacher data is loaded up front; windows come straight from the schedule."""

    def __init__(self, teacher_data: TeacherData, schedule: CurriculumSchedule) -> None:
        self.teacher = teacher_data
        self.schedule = schedule

    def window(self, t: int) -> tuple[int, int]:
        return self.schedule.window_at(t)


def online_interval(online_percent: float) -> int:
    """Gradient updates per online step for X% online (paper: one step every 100 / X updates)."""
    if not 0 < online_percent <= 100:
        raise DcurError(f"online percentage must be in (0, 100], got {online_percent}")
    return max(1, round(100.0 / online_percent))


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


def run_student(
    agent: Agent,
    train_cfg: TrainConfig,
    data: StudentData,
    online_env: EnvPort | None,
    online_percent: float,
    test_env: EnvPort,
    on_epoch: OnEpoch | None = None,
    checkpoint: StudentCheckpoint | None = None,
    checkpoint_every: int = 1,
    resume: StudentState | None = None,
    evaluation: str = "inline",
) -> list[EpochRecord]:
    """Train `agent` from `data` (plus X% online steps in `online_env`); one record per epoch.

    `online_percent` 0 is purely offline (then `online_env` may be None). The record
    of each epoch holds the curriculum window of the epoch's last update.
    Every `checkpoint_every` epochs (0: never) and after the last, `checkpoint` gets the
    loop's `StudentState`; with `resume` (the agent loaded, the environments restored
    to its states) the loop continues from it. `evaluation` (inline, concurrent or auto)
    says where the test episodes run; with the overlap measurement
    (`overlap_states` > 0), which is not thread-safe, it is always inline.
    """
    train_cfg.validate()
    if agent.members != 1:
        raise DcurError(f"run_student trains an agent of one member, not {agent.members}; see run_cohort")
    evaluation = student_evaluation_mode(evaluation, train_cfg.overlap_states)
    spec = test_env.spec
    check_spec(agent, spec, "test environment")
    check_teacher_data(data.teacher, spec)
    interval = 0
    student: ReplayBuffer | None = None
    total_steps = train_cfg.epochs * train_cfg.steps_per_epoch
    if online_percent:
        interval = online_interval(online_percent)
        if online_env is None:
            raise DcurError(f"{online_percent}% online needs an online environment")
        check_spec(agent, online_env.spec, "online environment")
        capacity = math.ceil((total_steps - train_cfg.update_after) / interval)
        student = ReplayBuffer(spec.observation_dim, spec.action_dim, capacity)
    rng = seed_run(train_cfg)
    test_env = CountingEnv(test_env)
    if online_env is not None and student is not None:
        online_env = CountingEnv(online_env, track_episode=True)
    first_epoch = 1
    if resume is not None:
        if (resume.student is None) != (student is None):
            raise DcurError("the checkpoint's online setting differs from the run's")
        if student is not None:
            if (resume.student.capacity, resume.student.obs_dim) != (student.capacity, student.obs_dim):
                raise DcurError("the checkpoint's student buffer does not fit this run")
            student = resume.student
            online_env.continue_from(resume.online_env)
        rng.bit_generator.state = resume.rng_state
        torch.set_rng_state(resume.torch_rng_state)
        test_env.continue_from(resume.test_env)
        first_epoch = resume.epoch + 1
    sampler = MixedSampler(data.teacher, student, rng)
    shaper = None
    if train_cfg.time_shaping_alpha > 0:
        from dcur_ros.appendix.shaping import make_time_shaper

        # Leaves the global torch RNG untouched; needs all teacher data (not over ROS).
        shaper = make_time_shaper(data.teacher, train_cfg)

    start_time = time.monotonic() - (0.0 if resume is None else resume.elapsed_s)
    records: list[EpochRecord] = []
    online_returns: list[float] = []

    def evaluate_epoch(epoch: int, student_size: int, window: tuple[int, int]) -> Callable:
        """Epoch `epoch`'s job: its test episodes, then (when measured) the overlap."""
        gradient_steps = max(0, epoch * train_cfg.steps_per_epoch - train_cfg.update_after)

        def job(policy: Agent, test_env: CountingEnv) -> tuple[EvaluationResult, float]:
            evaluation = evaluate(policy, test_env, train_cfg.num_test_episodes, train_cfg.max_ep_len,
                                  epoch=epoch, env_steps=student_size, gradient_steps=gradient_steps,
                                  start_time=start_time)
            overlap = math.nan
            if train_cfg.overlap_states > 0:
                overlap = measure_overlap(policy, test_env, data.teacher, window, train_cfg,
                                          seed=train_cfg.seed + epoch)
            return evaluation, overlap

        return job

    def finish_epoch(done: Evaluated) -> None:
        """Epoch k's effects, once its evaluation is done: record, on_epoch, checkpoint."""
        evaluation, overlap = done.result
        epoch_stats, window, student_size, online_return_mean, state = done.context
        record = epoch_record(evaluation, epoch_stats, window, student_size, online_return_mean, overlap)
        records.append(record)
        if on_epoch is not None:
            on_epoch(record, evaluation)
        if state is not None:
            state.test_env = done.test_env
            checkpoint(state)

    window = data.window(train_cfg.update_after)
    obs, ep_ret, ep_len = None, 0.0, 0
    if student is not None:
        if resume is None:
            obs = online_env.reset()
        else:
            obs = np.asarray(resume.observation, dtype=np.float64)
            ep_ret, ep_len = resume.ep_ret, resume.ep_len
    # Closing the evaluator waits for the evaluations still running: no record is lost.
    with Evaluator(test_env, evaluation, finish_epoch) as evaluator:
        for epoch in range(first_epoch, train_cfg.epochs + 1):
            epoch_end = epoch * train_cfg.steps_per_epoch
            # Epochs that end before update_after have no updates; they are still evaluated.
            for t in range(max(train_cfg.update_after, epoch_end - train_cfg.steps_per_epoch), epoch_end):
                if student is not None and (t - train_cfg.update_after) % interval == 0:
                    transition = online_env.step(agent.act(obs[None], False, [rng])[0])
                    student.add(transition.observation, transition.action, transition.reward,
                                transition.next_observation, transition.terminated)
                    ep_ret += transition.reward
                    ep_len += 1
                    obs = transition.next_observation
                    if transition.done or ep_len >= train_cfg.max_ep_len:
                        online_returns.append(ep_ret)
                        obs = online_env.reset()
                        ep_ret, ep_len = 0.0, 0

                window = data.window(t)
                batch, _ = sampler.sample(agent.batch_size, *window)
                if shaper is not None:
                    batch = shaper.shape(batch)
                agent.update(one_member(batch), t)
                evaluator.deliver()

            student_size = 0 if student is None else student.size
            policy, agent_state = evaluator.snapshot(agent, epoch)
            state = None
            if checkpoint is not None and checkpoint_every > 0 and (
                    epoch % checkpoint_every == 0 or epoch == train_cfg.epochs):
                state = StudentState(
                    epoch=epoch, rng_state=rng.bit_generator.state, torch_rng_state=torch.get_rng_state(),
                    elapsed_s=time.monotonic() - start_time, test_env=None,
                    # copy.copy(student): its first rows, which never change (the buffer only appends).
                    student=copy.copy(student), online_env=None if student is None else online_env.state(obs),
                    observation=None if obs is None else np.array(obs, dtype=np.float64),
                    ep_ret=ep_ret, ep_len=ep_len, agent_state=agent_state)
            epoch_stats = agent.stats.take()[0]
            evaluator.submit(epoch, policy, evaluate_epoch(epoch, student_size, window),
                             (epoch_stats, window, student_size, mean_or_nan(online_returns), state))
            online_returns = []
            evaluator.deliver()
    return records
