"""A run's training with its files: the part that in-process runs and the ROS nodes share.

`execute_teach` and `execute_learn` build the agent, open the run log (config.json,
progress.csv, test_returns.csv) and, unless the run has `tensorboard` off, its TensorBoard
scalars (OUT/tensorboard/), run the loop of `dcur_ros.teach` or `dcur_ros.learn` against
whatever environments and teacher data they are handed (gymnasium in this process, or the
simulator and player nodes over ROS), and save the final policy. Because both paths call
these, the same run with the same seed writes the same files. Students train as a cohort
(`LearnCohort`); a single student is a cohort of one (`LearnCohort.of_run`).

Both checkpoint the loop every `checkpoint_every` epochs to OUT/checkpoint (a teacher's:
`dcur_ros.results.resume`; a cohort's: `dcur_ros.results.student_checkpoint`); handed a
loaded checkpoint (`resume`), they load the agent, keep the CSV rows up to its epoch and
continue the loop from it. The environments (and a teacher's bag) must already have been
brought to the checkpoint by the launcher.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

from dcur_ros.algos import make_agent
from dcur_ros.algos.agent import resolve_device
from dcur_ros.bag.reader import read_provenance
from dcur_ros.cohort.data import CohortData
from dcur_ros.errors import DcurError
from dcur_ros.evaluation.episodes import EpochRecord
from dcur_ros.learn import OnMemberEpoch, run_students
from dcur_ros.results.policy_file import POLICY_FILE, save_member_policies, save_policy
from dcur_ros.results.resume import Loaded, TeacherCheckpointer, reopen_runlog
from dcur_ros.results.runlog import RunLog
from dcur_ros.results.student_checkpoint import StudentCheckpointer
from dcur_ros.results.tensorboard import open_tensorboard
from dcur_ros.run import LearnCohort, LearnRun, TeachRun
from dcur_ros.teach import run_teacher
from dcur_ros.transitions import EnvPort, EvaluationResult, TransitionSink

OnEpoch = Callable[[EpochRecord, EvaluationResult], None]


@contextlib.contextmanager
def epoch_logger(run: TeachRun | LearnRun, document: Mapping[str, Any], overwrite: bool,
                 resume: Loaded | None, on_epoch: OnEpoch | None) -> Iterator[OnEpoch]:
    """Open the run log and TensorBoard log of `run`; yield the callback that writes an epoch to both.

    A resumed run (`resume`, a loaded checkpoint) keeps its rows up to the checkpoint's
    epoch. The callback passes each epoch on to `on_epoch`.
    """
    with contextlib.ExitStack() as stack:
        if resume is None:
            # RunLog first: it refuses a non-empty run directory, which OUT/tensorboard would make it.
            runlog = stack.enter_context(RunLog(run.out, document, overwrite=overwrite))
            board = stack.enter_context(open_tensorboard(run.out, run.tensorboard, overwrite))
        else:
            board = stack.enter_context(open_tensorboard(run.out, run.tensorboard, True))
            runlog = stack.enter_context(reopen_runlog(run.out, document, resume.epoch, board))

        def log_epoch(record: EpochRecord, evaluation: EvaluationResult) -> None:
            runlog.write_epoch(record, evaluation)
            board.write_epoch(record)
            if on_epoch is not None:
                on_epoch(record, evaluation)

        yield log_epoch


def execute_teach(run: TeachRun, env: EnvPort, test_env: EnvPort, sink: TransitionSink | None,
                  on_epoch: OnEpoch | None = None, overwrite: bool | None = None,
                  resume: Loaded | None = None,
                  before_checkpoint: Callable[[Any], None] | None = None) -> list[EpochRecord]:
    """Train the teacher of `run` in `env`, testing in `test_env`; every step goes to `sink`.

    `resume` is a loaded checkpoint (`dcur_ros.results.resume.load_teacher_checkpoint`) to
    continue from; `before_checkpoint(state)` runs before each checkpoint is written.
    """
    spec = env.spec
    if spec.env_id != run.env_id:
        raise DcurError(f"the run is for {run.env_id}, but the environment is {spec.env_id}")
    agent = make_agent(run.algo, spec, run.config.algo, [run.seed])
    if resume is not None:
        agent.load_state_dict(resume.agent_state)
    document = {**run.to_dict(), "producer": run.producer}
    overwrite = run.overwrite if overwrite is None else overwrite
    with epoch_logger(run, document, overwrite, resume, on_epoch) as log_epoch:
        # Once the run log has checked the run directory (OUT/checkpoint would make it non-empty).
        checkpointer = TeacherCheckpointer(run.out, agent, before=before_checkpoint, start=resume) \
            if run.checkpoint_every else None
        records = run_teacher(agent, run.config.train, env, test_env, sink=sink, on_epoch=log_epoch,
                              checkpoint=checkpointer,
                              checkpoint_every=run.checkpoint_every,
                              resume=None if resume is None else resume.loop, evaluation=run.evaluation)
    save_policy(run.out / POLICY_FILE, agent, 0, run.config, spec)
    return records


def execute_learn(cohort: LearnCohort, data: CohortData, online_envs: Sequence[EnvPort] | None,
                  test_envs: Sequence[EnvPort], teacher_provenance: Mapping[str, Any] | None = None,
                  on_epoch: OnMemberEpoch | None = None, resume: Loaded | None = None,
                  overwrite: bool = True) -> list[list[EpochRecord]]:
    """Train every member of `cohort` (a single student: a cohort of one) from `data`; save each policy.

    Member m tests in `test_envs[m]` (and steps online in `online_envs[m]`). Its run log and
    TensorBoard scalars go to its own directory, as its single run's would, with one more
    key in config.json when it trains in a cohort, "cohort", naming it. The loop checkpoints
    to COHORT/checkpoint every `cohort.checkpoint_every` epochs (0: never). `resume` is a
    loaded checkpoint (`load_student_checkpoint`) to continue from, the environments already
    brought to its state: each member's CSVs keep their rows up to its epoch. A launcher that
    has prepared the directories (`dcur_ros.launch.resuming.start_cohort`) lets the run logs
    write over them (`overwrite`); a node started on its own refuses a member directory with
    files unless its `overwrite` parameter says otherwise.
    """
    members = cohort.members
    if len(test_envs) != len(members):
        raise DcurError(f"a cohort of {len(members)} needs as many test environments, got {len(test_envs)}")
    spec = test_envs[0].spec
    device = resolve_device(cohort.device)
    first = members[0]
    agent = make_agent(first.algo, spec, first.config.algo, cohort.seeds, device)
    if resume is not None:
        agent.load_state_dict(resume.agent_state)
    if teacher_provenance is None:
        teacher_provenance = read_provenance(first.bag)
    documents = [student_document(member, spec.env_id, data, teacher_provenance,
                                  None if cohort.single else {"out": str(cohort.out), "members": len(members),
                                                              "index": index, "device": str(device)})
                 for index, member in enumerate(members)]
    with contextlib.ExitStack() as stack:
        passed_on = [None if on_epoch is None else functools.partial(on_epoch, m)
                     for m in range(len(members))]
        writers = [stack.enter_context(epoch_logger(member, document, overwrite, resume, passed_on[m]))
                   for m, (member, document) in enumerate(zip(members, documents, strict=True))]
        # Once the run logs have checked their directories: a single run's OUT/checkpoint would make
        # its OUT non-empty.
        checkpointer = StudentCheckpointer(cohort.out, members, agent, resume) \
            if cohort.checkpoint_every else None

        def log_epoch(m: int, record: EpochRecord, result: EvaluationResult) -> None:
            writers[m](record, result)

        records = run_students(agent, [member.config.train for member in members], data,
                               online_envs if first.online_percent else None, first.online_percent, test_envs,
                               on_epoch=log_epoch, checkpoint=checkpointer,
                               checkpoint_every=cohort.checkpoint_every,
                               resume=None if resume is None else resume.loop, evaluation=first.evaluation)
    save_member_policies(members, agent, spec)
    return records


def student_document(member: LearnRun, env_id: str, data: CohortData,
                     teacher_provenance: Mapping[str, Any],
                     cohort: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """What a student's config.json records: its run, the environment, how it ran, the teacher data's
    size and provenance, and the `cohort` it trained in, if any (`run.LOG_ENTRIES`)."""
    document = {**member.to_dict(), "env_id": env_id, "producer": member.producer,
                "teacher_size": data.teacher.n, "teacher_provenance": dict(teacher_provenance)}
    return document if cohort is None else {**document, "cohort": dict(cohort)}
